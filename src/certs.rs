//! `edgetrace certs`: the bus's certificate authority, one certificate per service, and the
//! router config that authenticates them (mutual TLS) and authorises each by its certificate's
//! common name, denying everything not allowed.
//!
//! Common names: `router`, `gateway`, `{cell}-{camera|detector|kinematics|arm-driver|calibration}`
//! for every cell, and any `--readers` (read-only clients such as a monitoring dashboard). The CA
//! (`ca.pem`, `ca.key`) is kept in the output folder: a second run with more cells, or more
//! readers, reuses it, issues only the certificates that are missing and rewrites `zenohd.json5`,
//! which is how a real cell joins the stack (see deploy/README.md).
//!
//! The access control (zenohd `access_control`, `default_permission: "deny"`), ingress, by
//! common name:
//! - everyone with a certificate may subscribe, declare liveliness subscribers, query
//!   liveliness and reply; the router forwards (egress) everything on `edgetrace/**`;
//! - a cell's services may put, query and declare queryables only under their own cell's
//!   `edgetrace/cell/{cell}/**`, and each declares only its own liveliness token
//!   `edgetrace/cell/{cell}/alive/{service}`;
//! - `arm/command` and `base/command`: only that cell's kinematics and calibration, and the
//!   gateway (its e-stop is a Stop on `arm/command`);
//! - `camera/**`: only that cell's camera;
//! - `trace/start`, `trace/cancel`: only the gateway queries them;
//! - readers: nothing but the reading above.

use anyhow::{Context, Result, bail};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

/// The services of one cell that hold a certificate of their own.
pub const CELL_SERVICES: [&str; 5] = [
    "camera",
    "detector",
    "kinematics",
    "arm-driver",
    "calibration",
];
const CA_NAME: &str = "edgetrace bus CA";

#[derive(clap::Args)]
pub struct CertsArgs {
    /// Where the CA, the certificates (`{name}.pem`, `{name}.key`) and `zenohd.json5` go.
    #[arg(long)]
    out: PathBuf,
    /// The cells, comma-separated (e.g. cell-1,cell-2,cell-3).
    #[arg(long, value_delimiter = ',', required = true)]
    cells: Vec<String>,
    /// Read-only clients (e.g. a dashboard), comma-separated: they may subscribe, never publish.
    #[arg(long, value_delimiter = ',')]
    readers: Vec<String>,
    /// Host names (DNS) the router's certificate is valid for, besides `router` and `localhost`.
    #[arg(long, value_delimiter = ',')]
    router_names: Vec<String>,
    /// Where the router finds this folder (written into zenohd.json5).
    #[arg(long, default_value = "/etc/edgetrace/certs")]
    mount: String,
    /// Where the router config goes (default: zenohd.json5 in --out).
    #[arg(long)]
    router_config: Option<PathBuf>,
}

pub fn run(args: CertsArgs) -> Result<bool> {
    for name in args.cells.iter().chain(&args.readers) {
        edgetrace_bus::keys::validate_name("cell", name)
            .map_err(|e| anyhow::anyhow!("--cells/--readers: {e}"))?;
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let (ca_params, ca_key, made) = load_or_make_ca(&args.out)?;
    if made {
        eprintln!("made a new CA in {}", args.out.display());
    }
    let issuer = Issuer::new(ca_params, ca_key);
    let mut router_names = vec!["router".to_string(), "localhost".to_string()];
    router_names.extend(args.router_names.iter().cloned());
    let mut issued = Vec::new();
    if issue(&args.out, &issuer, "router", &router_names)? {
        issued.push("router".to_string());
    }
    for name in service_names(&args.cells)
        .into_iter()
        .chain(args.readers.iter().cloned())
    {
        if issue(&args.out, &issuer, &name, std::slice::from_ref(&name))? {
            issued.push(name);
        }
    }
    let config = router_config(&args.cells, &args.readers, &args.mount);
    let path = args
        .router_config
        .clone()
        .unwrap_or_else(|| args.out.join("zenohd.json5"));
    let text = format!(
        "// The zenohd router of the edgetrace stack, written by `edgetrace certs --cells {}`:\n\
         // mutual TLS on every link, access control by certificate common name, default deny.\n{}\n",
        args.cells.join(","),
        serde_json::to_string_pretty(&config)?
    );
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "issued {} certificate(s){}; router config {}",
        issued.len(),
        if issued.is_empty() {
            String::new()
        } else {
            format!(" ({})", issued.join(", "))
        },
        path.display()
    );
    Ok(true)
}

/// Every certificate's common name but the router's and the readers'.
pub fn service_names(cells: &[String]) -> Vec<String> {
    let mut names = vec!["gateway".to_string()];
    for cell in cells {
        names.extend(CELL_SERVICES.iter().map(|s| format!("{cell}-{s}")));
    }
    names
}

fn ca_params() -> Result<CertificateParams> {
    let mut params = CertificateParams::new(Vec::<String>::new())?;
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, CA_NAME);
    params.distinguished_name = dn;
    params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    params.not_before = rcgen::date_time_ymd(2025, 1, 1);
    params.not_after = rcgen::date_time_ymd(2035, 1, 1);
    Ok(params)
}

/// The CA of `dir` (`ca.pem`, `ca.key`), or a new one written there.
fn load_or_make_ca(dir: &Path) -> Result<(CertificateParams, KeyPair, bool)> {
    let (cert, key) = (dir.join("ca.pem"), dir.join("ca.key"));
    match (cert.exists(), key.exists()) {
        (true, true) => {
            let pem = std::fs::read_to_string(&key)
                .with_context(|| format!("reading {}", key.display()))?;
            let key = KeyPair::from_pem(&pem).with_context(|| format!("{}", key.display()))?;
            Ok((ca_params()?, key, false))
        }
        (false, false) => {
            let key_pair = KeyPair::generate()?;
            let params = ca_params()?;
            let ca = params.self_signed(&key_pair)?;
            write_private(&key, &key_pair.serialize_pem())?;
            std::fs::write(&cert, ca.pem())?;
            Ok((params, key_pair, true))
        }
        _ => bail!(
            "{} has only one of ca.pem and ca.key: restore the other, or empty the folder to start a new CA",
            dir.display()
        ),
    }
}

/// Writes `{name}.pem` and `{name}.key` signed by the CA, unless both exist (returns false).
fn issue(
    dir: &Path,
    issuer: &Issuer<'_, KeyPair>,
    name: &str,
    dns_names: &[String],
) -> Result<bool> {
    let (cert, key) = (
        dir.join(format!("{name}.pem")),
        dir.join(format!("{name}.key")),
    );
    if cert.exists() && key.exists() {
        return Ok(false);
    }
    let mut alt_names = dns_names.to_vec();
    if name == "router" {
        alt_names.push("127.0.0.1".into());
    }
    // DNS names, and IP addresses where a name parses as one.
    let mut params = CertificateParams::new(alt_names)?;
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, name);
    params.distinguished_name = dn;
    params.is_ca = IsCa::ExplicitNoCa;
    params.key_usages = vec![
        KeyUsagePurpose::DigitalSignature,
        KeyUsagePurpose::KeyEncipherment,
    ];
    // Every certificate serves both ends: services connect (client), the router listens
    // (server), and a service in peer mode does both.
    params.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    params.not_before = rcgen::date_time_ymd(2025, 1, 1);
    params.not_after = rcgen::date_time_ymd(2035, 1, 1);
    let key_pair = KeyPair::generate()?;
    let signed = params.signed_by(&key_pair, issuer)?;
    write_private(&key, &key_pair.serialize_pem())?;
    std::fs::write(&cert, signed.pem()).with_context(|| format!("writing {}", cert.display()))?;
    Ok(true)
}

/// A private key, readable by its owner only (and by the container user the folder is
/// mounted for: the compose services run as `edgetrace`, so the folder's owner decides).
fn write_private(path: &Path, pem: &str) -> Result<()> {
    std::fs::write(path, pem).with_context(|| format!("writing {}", path.display()))?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o644))?;
    }
    Ok(())
}

fn rule(id: &str, flow: &str, messages: &[&str], keys: &[String], permission: &str) -> Value {
    json!({"id": id, "flows": [flow], "messages": messages, "key_exprs": keys, "permission": permission})
}

/// The router's zenohd config: mutual TLS on `tls/[::]:7447` (TCP, the services' liveliness) and
/// `quic/[::]:7447` (UDP, their data) with the certificates under `mount`, and access
/// control by common name, default deny (see the module doc).
pub fn router_config(cells: &[String], readers: &[String], mount: &str) -> Value {
    let all = vec!["edgetrace/**".to_string()];
    let mut rules = vec![
        rule(
            "forward",
            "egress",
            &[
                "put",
                "delete",
                "declare_subscriber",
                "query",
                "declare_queryable",
                "reply",
                "liveliness_token",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            &all,
            "allow",
        ),
        rule(
            "read",
            "ingress",
            &[
                "declare_subscriber",
                "declare_liveliness_subscriber",
                "liveliness_query",
                "reply",
            ],
            &all,
            "allow",
        ),
        rule("gateway", "ingress", &["query"], &all, "allow"),
        rule(
            "estop",
            "ingress",
            &["put"],
            &["edgetrace/cell/*/arm/command".to_string()],
            "allow",
        ),
        rule(
            "gateway-alive",
            "ingress",
            &["liveliness_token"],
            &[
                "edgetrace/gateway/**".to_string(),
                "edgetrace/cell/*/alive/gateway".to_string(),
            ],
            "allow",
        ),
    ];
    // One subject per common name, with every rule that applies to it in one policy: zenohd
    // allows a message when any of a link's subjects allows it, so a deny only overrides the
    // allows of its own subject.
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    let mut grant = |cn: &str, rules: Vec<String>| {
        subjects.push(json!({"id": cn, "cert_common_names": [cn]}));
        let mut all_rules = vec!["forward".to_string(), "read".to_string()];
        all_rules.extend(rules);
        policies.push(json!({"id": cn, "rules": all_rules, "subjects": [cn]}));
    };
    grant(
        "gateway",
        vec!["gateway".into(), "estop".into(), "gateway-alive".into()],
    );
    for reader in readers {
        grant(reader, vec![]);
    }
    for cell in cells {
        let prefix = format!("edgetrace/cell/{cell}");
        let own = format!("{cell}-own");
        rules.push(rule(
            &own,
            "ingress",
            &["put", "delete", "query", "declare_queryable"],
            &[format!("{prefix}/**")],
            "allow",
        ));
        let motion = format!("{cell}-motion-only-kinematics");
        rules.push(rule(
            &motion,
            "ingress",
            &["put", "delete"],
            &[
                format!("{prefix}/arm/command"),
                format!("{prefix}/base/command"),
            ],
            "deny",
        ));
        let camera = format!("{cell}-camera-only-camera");
        rules.push(rule(
            &camera,
            "ingress",
            &["put", "delete", "declare_queryable"],
            &[format!("{prefix}/camera/**")],
            "deny",
        ));
        let trace = format!("{cell}-trace-only-gateway");
        rules.push(rule(
            &trace,
            "ingress",
            &["query"],
            &[
                format!("{prefix}/trace/start"),
                format!("{prefix}/trace/cancel"),
            ],
            "deny",
        ));
        for service in CELL_SERVICES {
            let cn = format!("{cell}-{service}");
            let alive = format!("{cn}-alive");
            rules.push(rule(
                &alive,
                "ingress",
                &["liveliness_token"],
                &[format!("{prefix}/alive/{service}")],
                "allow",
            ));
            let mut own_rules = vec![own.clone(), trace.clone(), alive];
            if !matches!(service, "kinematics" | "calibration") {
                own_rules.push(motion.clone());
            }
            if service != "camera" {
                own_rules.push(camera.clone());
            }
            grant(&cn, own_rules);
        }
    }
    json!({
        "mode": "router",
        "listen": {"endpoints": ["tls/[::]:7447", "quic/[::]:7447"]},
        "scouting": {"multicast": {"enabled": false}},
        "transport": {"link": {"tls": {
            "root_ca_certificate": format!("{mount}/ca.pem"),
            "listen_certificate": format!("{mount}/router.pem"),
            "listen_private_key": format!("{mount}/router.key"),
            "enable_mtls": true,
        }}},
        "access_control": {
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_router_config_denies_by_default_and_names_every_subject() {
        let config = router_config(&["cell-1".into()], &["viewer".into()], "/certs");
        let acl = &config["access_control"];
        assert_eq!(acl["default_permission"], "deny");
        let subjects = acl["subjects"].as_array().unwrap();
        let names: Vec<&str> = subjects
            .iter()
            .map(|s| s["cert_common_names"][0].as_str().unwrap())
            .collect();
        assert!(names.contains(&"cell-1-kinematics") && names.contains(&"viewer"));
        assert_eq!(names.len(), 2 + CELL_SERVICES.len());
        // Every policy names rules and subjects that exist.
        let rule_ids: Vec<&str> = acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["id"].as_str().unwrap())
            .collect();
        let subject_ids: Vec<&str> = subjects.iter().map(|s| s["id"].as_str().unwrap()).collect();
        for policy in acl["policies"].as_array().unwrap() {
            for r in policy["rules"].as_array().unwrap() {
                assert!(rule_ids.contains(&r.as_str().unwrap()), "{r}");
            }
            for s in policy["subjects"].as_array().unwrap() {
                assert!(subject_ids.contains(&s.as_str().unwrap()), "{s}");
            }
        }
        assert_eq!(
            config["transport"]["link"]["tls"]["root_ca_certificate"],
            "/certs/ca.pem"
        );
    }

    #[test]
    fn a_second_run_keeps_the_ca_and_issues_only_new_certificates() {
        let dir = tempfile::tempdir().unwrap();
        let args = |cells: &[&str]| CertsArgs {
            out: dir.path().to_path_buf(),
            cells: cells.iter().map(|c| c.to_string()).collect(),
            readers: vec![],
            router_names: vec![],
            mount: "/certs".into(),
            router_config: None,
        };
        run(args(&["cell-1"])).unwrap();
        let ca = std::fs::read_to_string(dir.path().join("ca.pem")).unwrap();
        let kin = std::fs::read_to_string(dir.path().join("cell-1-kinematics.pem")).unwrap();
        run(args(&["cell-1", "cell-2"])).unwrap();
        assert_eq!(
            std::fs::read_to_string(dir.path().join("ca.pem")).unwrap(),
            ca
        );
        assert_eq!(
            std::fs::read_to_string(dir.path().join("cell-1-kinematics.pem")).unwrap(),
            kin
        );
        assert!(dir.path().join("cell-2-kinematics.key").exists());
        let config = std::fs::read_to_string(dir.path().join("zenohd.json5")).unwrap();
        assert!(config.contains("cell-2-arm-driver"));
    }
}
