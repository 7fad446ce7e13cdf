//! Who may do what on each key of a cell: the one table the router's access control is written
//! from (`edgetrace certs`) and deploy/README.md describes.
//!
//! Every grant names exact keys, never a wildcard: zenohd lets a message through only when an
//! allow rule's key expression includes the message's key, so an exact allow admits that key and
//! nothing else (a put on `…/arm/comm$*` or `…/*/command` is included by no exact key, and is
//! denied). The gateway and read-only clients subscribe to everything (`edgetrace/**`); each
//! cell service subscribes only to the keys its row lists as read by it.

use crate::keys::{self, CellId};

/// A holder of a certificate of the bus, as the table knows it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Party {
    Camera,
    Detector,
    Kinematics,
    ArmDriver,
    /// `edgetrace calibrate`: moves the arm while watching the camera.
    Calibration,
    Gateway,
}

impl Party {
    /// The services of a cell, each with a certificate `{cell}-{name}`.
    pub const CELL_SERVICES: [Party; 5] = [
        Party::Camera,
        Party::Detector,
        Party::Kinematics,
        Party::ArmDriver,
        Party::Calibration,
    ];

    /// The service's name: its certificate is `{cell}-{name}`, its token `alive/{name}`.
    pub fn name(self) -> &'static str {
        match self {
            Party::Camera => "camera",
            Party::Detector => "detector",
            Party::Kinematics => "kinematics",
            Party::ArmDriver => "arm-driver",
            Party::Calibration => "calibration",
            Party::Gateway => "gateway",
        }
    }
}

/// How a key is used: published and subscribed, or served and queried.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Use {
    /// `writers` put (and delete), `readers` subscribe.
    Topic,
    /// `writers` declare the queryable (and reply), `readers` query.
    Service,
}

/// One key of a cell and who may use it.
#[derive(Clone, Debug, PartialEq)]
pub struct Grant {
    pub key: String,
    pub uses: Use,
    pub writers: &'static [Party],
    /// Besides the gateway and read-only clients, which read every key.
    pub readers: &'static [Party],
}

/// The grants of one cell's keys, one row per key.
pub fn cell_grants(cell: &CellId) -> Vec<Grant> {
    use Party::*;
    let topic = |key: &str, writers, readers| Grant {
        key: key.to_string(),
        uses: Use::Topic,
        writers,
        readers,
    };
    let service = |key: &str, writers, readers| Grant {
        key: key.to_string(),
        uses: Use::Service,
        writers,
        readers,
    };
    vec![
        topic(
            keys::camera_info(cell).as_str(),
            &[Camera],
            &[Detector, Calibration],
        ),
        topic(
            keys::camera_frame(cell).as_str(),
            &[Camera],
            &[Detector, Calibration],
        ),
        service(keys::ground_truth(cell).as_str(), &[Camera], &[Gateway]),
        topic(
            keys::detector_edge(cell).as_str(),
            &[Detector],
            &[Kinematics],
        ),
        service(
            keys::detector_method(cell).as_str(),
            &[Detector],
            &[Kinematics],
        ),
        topic(
            keys::arm_state(cell).as_str(),
            &[ArmDriver],
            &[Camera, Kinematics, Calibration],
        ),
        topic(
            keys::arm_command(cell).as_str(),
            &[Kinematics, Calibration],
            &[ArmDriver, Kinematics],
        ),
        topic(keys::arm_estop(cell).as_str(), &[Gateway], &[ArmDriver]),
        topic(keys::base_state(cell).as_str(), &[ArmDriver], &[Kinematics]),
        topic(
            keys::base_command(cell).as_str(),
            &[Kinematics],
            &[ArmDriver],
        ),
        service(keys::trace_start(cell).as_str(), &[Kinematics], &[Gateway]),
        service(keys::trace_cancel(cell).as_str(), &[Kinematics], &[Gateway]),
        service(keys::trace_status(cell).as_str(), &[Kinematics], &[Gateway]),
        service(keys::cell_info(cell).as_str(), &[Kinematics], &[Gateway]),
        topic(keys::trace_progress(cell).as_str(), &[Kinematics], &[]),
        topic(keys::trace_result(cell).as_str(), &[Kinematics], &[]),
    ]
}

/// What one party may do on a cell's keys, as exact keys per kind of message.
#[derive(Debug, Default, PartialEq)]
pub struct Allowed {
    /// put and delete.
    pub put: Vec<String>,
    pub subscribe: Vec<String>,
    pub declare_queryable: Vec<String>,
    pub query: Vec<String>,
    /// Liveliness tokens it may declare.
    pub token: Vec<String>,
}

/// What `party` may do on `cell`'s keys (the gateway's and readers' subscriptions to everything
/// are not listed here: they are not per cell).
pub fn allowed(cell: &CellId, party: Party) -> Allowed {
    let mut allowed = Allowed::default();
    for grant in cell_grants(cell) {
        let writes = grant.writers.contains(&party);
        let reads = grant.readers.contains(&party);
        let (write_list, read_list) = match grant.uses {
            Use::Topic => (&mut allowed.put, &mut allowed.subscribe),
            Use::Service => (&mut allowed.declare_queryable, &mut allowed.query),
        };
        if writes {
            write_list.push(grant.key.clone());
        }
        if reads {
            read_list.push(grant.key);
        }
    }
    if party != Party::Gateway {
        allowed.token.push(keys::alive(cell, party.name()));
    }
    allowed
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell() -> CellId {
        "cell-1".parse().unwrap()
    }

    #[test]
    fn every_grant_is_an_exact_key_of_its_cell_with_one_kind_of_writer() {
        let grants = cell_grants(&cell());
        for grant in &grants {
            assert!(grant.key.starts_with("edgetrace/cell/cell-1/"), "{grant:?}");
            assert!(
                !grant.key.contains('*') && !grant.key.contains('$'),
                "{grant:?}"
            );
            assert!(!grant.writers.is_empty(), "{grant:?}");
        }
        let mut keys: Vec<&str> = grants.iter().map(|g| g.key.as_str()).collect();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), grants.len(), "a key listed twice");
    }

    #[test]
    fn only_the_kinematics_and_calibration_move_the_arm_and_only_the_gateway_stops_it() {
        let command = keys::arm_command(&cell()).as_str().to_string();
        let estop = keys::arm_estop(&cell()).as_str().to_string();
        for party in Party::CELL_SERVICES.into_iter().chain([Party::Gateway]) {
            let may = allowed(&cell(), party);
            assert_eq!(
                may.put.contains(&command),
                matches!(party, Party::Kinematics | Party::Calibration),
                "{party:?}"
            );
            assert_eq!(
                may.put.contains(&estop),
                party == Party::Gateway,
                "{party:?}"
            );
        }
        let gateway = allowed(&cell(), Party::Gateway);
        assert_eq!(gateway.put, vec![estop]);
        assert!(gateway.declare_queryable.is_empty() && gateway.token.is_empty());
        assert!(
            gateway
                .query
                .contains(&keys::trace_start(&cell()).to_string())
        );
    }

    #[test]
    fn each_service_serves_and_queries_only_its_own_services() {
        let detector = allowed(&cell(), Party::Detector);
        assert_eq!(
            detector.declare_queryable,
            vec![keys::detector_method(&cell()).to_string()]
        );
        assert!(detector.query.is_empty());
        assert_eq!(detector.put, vec![keys::detector_edge(&cell()).to_string()]);
        assert_eq!(
            detector.token,
            vec!["edgetrace/cell/cell-1/alive/detector".to_string()]
        );
        let kinematics = allowed(&cell(), Party::Kinematics);
        assert_eq!(
            kinematics.query,
            vec![keys::detector_method(&cell()).to_string()]
        );
        assert!(kinematics.declare_queryable.len() == 4);
        assert!(allowed(&cell(), Party::Camera).query.is_empty());
    }
}
