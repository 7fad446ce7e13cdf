//! `edgetrace certs`: the bus's certificate authority, one certificate per service, and the
//! router config that authenticates them (mutual TLS) and authorises each by its certificate's
//! common name, denying everything not allowed.
//!
//! Common names: `router`, `gateway`, `{cell}-{camera|detector|kinematics|arm-driver|calibration}`
//! for every cell, and any `--readers` (read-only clients such as a monitoring dashboard). The CA
//! (`ca.pem`, `ca.key`) is kept in `--ca-dir` (the output folder unless told otherwise): a second
//! run with more cells, or more readers, reuses it, issues only the certificates that are
//! missing and rewrites `zenohd.json5`, which is how a real cell joins the stack (see
//! deploy/README.md). Private keys are written for their owner only (0600, and `--key-owner`
//! gives them to the user the containers run as); certificates last `--days` (a year).
//!
//! The access control (zenohd `access_control`, `default_permission: "deny"`) is written from
//! [`edgetrace_bus::access`]'s table, by common name, with exact keys only:
//! - everyone with a certificate may watch and query liveliness; the router forwards (egress)
//!   everything on `edgetrace/**` to whoever the ingress rules let subscribe;
//! - the gateway and readers subscribe to everything; a cell's service subscribes, puts,
//!   serves, queries and declares its liveliness token only on the exact keys its row grants;
//! - the gateway puts only the e-stop (`arm/estop`) and queries the cells' services;
//! - readers do nothing else.

use anyhow::{Context, Result, bail};
use edgetrace_bus::CellId;
use edgetrace_bus::access::{self, Allowed, Party};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

const CA_NAME: &str = "edgetrace bus CA";

#[derive(clap::Args)]
pub struct CertsArgs {
    /// Where the certificates (`{name}.pem`, `{name}.key`) and `zenohd.json5` go.
    #[arg(long)]
    out: PathBuf,
    /// Where the CA's key is kept (`ca.key`, with a copy of `ca.pem`); default: --out. Keep it
    /// off the hosts that run the stack: it mints any certificate.
    #[arg(long)]
    ca_dir: Option<PathBuf>,
    /// The cells, comma-separated (e.g. cell-1,cell-2,cell-3).
    #[arg(long, value_delimiter = ',', required = true)]
    cells: Vec<String>,
    /// Read-only clients (e.g. a dashboard), comma-separated: they may subscribe, never publish.
    #[arg(long, value_delimiter = ',')]
    readers: Vec<String>,
    /// Host names (DNS) the router's certificate is valid for, besides `router` and `localhost`.
    #[arg(long, value_delimiter = ',')]
    router_names: Vec<String>,
    /// Host names the gateway's certificate (also its HTTPS one) is valid for, besides
    /// `gateway`, `localhost` and 127.0.0.1.
    #[arg(long, value_delimiter = ',')]
    gateway_names: Vec<String>,
    /// How long new certificates last, in days.
    #[arg(long, default_value_t = 365)]
    days: u32,
    /// Give every private key written to this user (`UID` or `UID:GID`, as numbers): the user
    /// the services run as (10001 in the edgetrace images). Needs the right to chown (root).
    #[arg(long)]
    key_owner: Option<String>,
    /// Where the router finds its files (written into zenohd.json5): compose's secrets folder.
    #[arg(long, default_value = "/run/secrets")]
    mount: String,
    /// Where the router config goes (default: zenohd.json5 in --out).
    #[arg(long)]
    router_config: Option<PathBuf>,
}

/// The private keys' owner, from `UID` or `UID:GID`.
fn parse_owner(owner: &str) -> Result<(u32, Option<u32>)> {
    let number = |s: &str| {
        s.parse::<u32>()
            .with_context(|| format!("--key-owner {owner:?}: expected UID or UID:GID, as numbers"))
    };
    Ok(match owner.split_once(':') {
        Some((uid, gid)) => (number(uid)?, Some(number(gid)?)),
        None => (number(owner)?, None),
    })
}

pub fn run(args: CertsArgs) -> Result<bool> {
    let cells = args
        .cells
        .iter()
        .map(|c| {
            c.parse::<CellId>()
                .map_err(|e| anyhow::anyhow!("--cells: {e}"))
        })
        .collect::<Result<Vec<_>>>()?;
    for name in &args.readers {
        edgetrace_bus::keys::validate_name("reader", name)
            .map_err(|e| anyhow::anyhow!("--readers: {e}"))?;
    }
    let keys = KeyFiles {
        owner: args.key_owner.as_deref().map(parse_owner).transpose()?,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let ca_dir = args.ca_dir.clone().unwrap_or_else(|| args.out.clone());
    std::fs::create_dir_all(&ca_dir).with_context(|| format!("creating {}", ca_dir.display()))?;
    let (ca_params, ca_key, made) = load_or_make_ca(&ca_dir, &args.out)?;
    if made {
        eprintln!("made a new CA in {}", ca_dir.display());
    }
    if ca_dir != args.out {
        std::fs::copy(ca_dir.join("ca.pem"), args.out.join("ca.pem"))
            .with_context(|| format!("copying ca.pem into {}", args.out.display()))?;
    }
    let issuer = Issuer::new(ca_params, ca_key);
    let validity = Validity::days_from_now(args.days)?;
    let mut router_names = vec!["router".to_string(), "localhost".to_string()];
    router_names.extend(args.router_names.iter().cloned());
    let mut gateway_names = vec![
        "gateway".to_string(),
        "localhost".to_string(),
        "127.0.0.1".to_string(),
    ];
    gateway_names.extend(args.gateway_names.iter().cloned());
    let mut issued = Vec::new();
    let mut to_issue = vec![
        ("router".to_string(), router_names),
        ("gateway".to_string(), gateway_names),
    ];
    for name in cell_service_names(&cells)
        .into_iter()
        .chain(args.readers.iter().cloned())
    {
        to_issue.push((name.clone(), vec![name]));
    }
    for (name, dns_names) in &to_issue {
        if issue(&args.out, &issuer, name, dns_names, &validity, &keys)? {
            issued.push(name.clone());
        }
    }
    let config = router_config(&cells, &args.readers, &args.mount);
    let path = args
        .router_config
        .clone()
        .unwrap_or_else(|| args.out.join("zenohd.json5"));
    let text = format!(
        "// The zenohd router of the edgetrace stack, written by `edgetrace certs --cells {}`:\n\
         // mutual TLS on every link, access control by certificate common name, exact keys only,\n\
         // default deny.\n{}\n",
        args.cells.join(","),
        serde_json::to_string_pretty(&config)?
    );
    std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    eprintln!(
        "issued {} certificate(s){}, valid until {}; router config {}",
        issued.len(),
        if issued.is_empty() {
            String::new()
        } else {
            format!(" ({})", issued.join(", "))
        },
        validity.not_after.date(),
        path.display()
    );
    Ok(true)
}

/// How private keys are written: for their owner only, and given to `owner` where set.
struct KeyFiles {
    owner: Option<(u32, Option<u32>)>,
}

impl KeyFiles {
    /// Writes a private key readable by its owner only (0600), created so from the start.
    fn write(&self, path: &Path, pem: &str) -> Result<()> {
        use std::io::Write;
        #[cfg(unix)]
        use std::os::unix::fs::OpenOptionsExt;
        let mut options = std::fs::OpenOptions::new();
        options.write(true).create(true).truncate(true);
        #[cfg(unix)]
        options.mode(0o600);
        let mut file = options
            .open(path)
            .with_context(|| format!("writing {}", path.display()))?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            // A key file that existed with wider permissions is narrowed too.
            file.set_permissions(std::fs::Permissions::from_mode(0o600))?;
        }
        file.write_all(pem.as_bytes())
            .with_context(|| format!("writing {}", path.display()))?;
        #[cfg(unix)]
        if let Some((uid, gid)) = self.owner {
            std::os::unix::fs::chown(path, Some(uid), gid).with_context(|| {
                format!(
                    "giving {} to user {uid} (--key-owner needs the right to chown: run as root)",
                    path.display()
                )
            })?;
        }
        Ok(())
    }
}

/// When new certificates start and stop being valid.
struct Validity {
    not_before: time::OffsetDateTime,
    not_after: time::OffsetDateTime,
}

impl Validity {
    /// From a day ago (clocks a little behind still accept it) to `days` from now.
    fn days_from_now(days: u32) -> Result<Self> {
        if days == 0 {
            bail!("--days must be at least 1");
        }
        let now = time::OffsetDateTime::now_utc();
        Ok(Self {
            not_before: now - time::Duration::days(1),
            not_after: now + time::Duration::days(i64::from(days)),
        })
    }
}

/// The common names of every cell's services.
fn cell_service_names(cells: &[CellId]) -> Vec<String> {
    cells
        .iter()
        .flat_map(|cell| {
            Party::CELL_SERVICES
                .iter()
                .map(move |s| format!("{cell}-{}", s.name()))
        })
        .collect()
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

/// The CA of `dir` (`ca.pem`, `ca.key`), or a new one written there, unless `out` already
/// holds certificates (of a CA whose folder was not given: a new CA would orphan them). Its key
/// stays with whoever runs this: it is never given to the services' user.
fn load_or_make_ca(dir: &Path, out: &Path) -> Result<(CertificateParams, KeyPair, bool)> {
    let (cert, key) = (dir.join("ca.pem"), dir.join("ca.key"));
    match (cert.exists(), key.exists()) {
        (true, true) => {
            let pem = std::fs::read_to_string(&key)
                .with_context(|| format!("reading {}", key.display()))?;
            let key = KeyPair::from_pem(&pem).with_context(|| format!("{}", key.display()))?;
            Ok((ca_params()?, key, false))
        }
        (false, false) => {
            if let Some(found) = certificate_in(out)? {
                bail!(
                    "{} has no CA (ca.pem, ca.key), yet {} already holds certificates ({}): point --ca-dir at the folder of the CA that issued them, or empty {} to start a new CA",
                    dir.display(),
                    out.display(),
                    found.display(),
                    out.display()
                );
            }
            let key_pair = KeyPair::generate()?;
            let params = ca_params()?;
            let ca = params.self_signed(&key_pair)?;
            KeyFiles { owner: None }.write(&key, &key_pair.serialize_pem())?;
            std::fs::write(&cert, ca.pem())?;
            Ok((params, key_pair, true))
        }
        _ => bail!(
            "{} has only one of ca.pem and ca.key: restore the other, or empty the folder to start a new CA",
            dir.display()
        ),
    }
}

/// A certificate (`*.pem`) already in `dir`, if any.
fn certificate_in(dir: &Path) -> Result<Option<PathBuf>> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("reading {}", dir.display())),
    };
    for entry in entries {
        let path = entry?.path();
        if path.extension().is_some_and(|e| e == "pem") {
            return Ok(Some(path));
        }
    }
    Ok(None)
}

/// Writes `{name}.pem` and `{name}.key` signed by the CA, unless both exist (returns false).
fn issue(
    dir: &Path,
    issuer: &Issuer<'_, KeyPair>,
    name: &str,
    alt_names: &[String],
    validity: &Validity,
    keys: &KeyFiles,
) -> Result<bool> {
    let (cert, key) = (
        dir.join(format!("{name}.pem")),
        dir.join(format!("{name}.key")),
    );
    if cert.exists() && key.exists() {
        return Ok(false);
    }
    let mut alt_names = alt_names.to_vec();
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
    params.not_before = validity.not_before;
    params.not_after = validity.not_after;
    let key_pair = KeyPair::generate()?;
    let signed = params.signed_by(&key_pair, issuer)?;
    keys.write(&key, &key_pair.serialize_pem())?;
    std::fs::write(&cert, signed.pem()).with_context(|| format!("writing {}", cert.display()))?;
    Ok(true)
}

fn rule(id: &str, flow: &str, messages: &[&str], keys: &[String]) -> Value {
    json!({"id": id, "flows": [flow], "messages": messages, "key_exprs": keys, "permission": "allow"})
}

/// The rules that give one common name what `allowed` lists, each kind of message its own
/// rule; none for a kind with no key (zenohd wants keys in every rule).
fn grant_rules(cn: &str, allowed: &Allowed) -> Vec<Value> {
    let kinds: [(&str, &[&str], &Vec<String>); 5] = [
        ("put", &["put", "delete"], &allowed.put),
        ("subscribe", &["declare_subscriber"], &allowed.subscribe),
        (
            "serve",
            &["declare_queryable", "reply"],
            &allowed.declare_queryable,
        ),
        ("query", &["query"], &allowed.query),
        ("alive", &["liveliness_token"], &allowed.token),
    ];
    kinds
        .into_iter()
        .filter(|(_, _, keys)| !keys.is_empty())
        .map(|(kind, messages, keys)| rule(&format!("{cn}-{kind}"), "ingress", messages, keys))
        .collect()
}

/// The router's zenohd config: mutual TLS on `tls/[::]:7447` (TCP, the services' liveliness) and
/// `quic/[::]:7447` (UDP, their data) with the certificates under `mount`, and access
/// control by common name, exact keys, default deny (see the module doc).
pub fn router_config(cells: &[CellId], readers: &[String], mount: &str) -> Value {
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
        ),
        rule(
            "presence",
            "ingress",
            &["declare_liveliness_subscriber", "liveliness_query"],
            &all,
        ),
        rule("read-all", "ingress", &["declare_subscriber"], &all),
    ];
    // One subject per common name, with every rule that applies to it in one policy.
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    let mut grant = |cn: &str, shared: &[&str], own: Vec<Value>| {
        subjects.push(json!({"id": cn, "cert_common_names": [cn]}));
        let mut ids: Vec<String> = ["forward", "presence"]
            .iter()
            .chain(shared)
            .map(|s| s.to_string())
            .collect();
        ids.extend(
            own.iter()
                .map(|r| r["id"].as_str().unwrap_or_default().to_string()),
        );
        rules.extend(own);
        policies.push(json!({"id": cn, "rules": ids, "subjects": [cn]}));
    };
    let mut gateway = Allowed::default();
    for cell in cells {
        let mut may = access::allowed(cell, Party::Gateway);
        gateway.put.append(&mut may.put);
        gateway.query.append(&mut may.query);
    }
    grant("gateway", &["read-all"], grant_rules("gateway", &gateway));
    for reader in readers {
        grant(reader, &["read-all"], vec![]);
    }
    for cell in cells {
        for service in Party::CELL_SERVICES {
            let cn = format!("{cell}-{}", service.name());
            let own = grant_rules(&cn, &access::allowed(cell, service));
            grant(&cn, &[], own);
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

    fn cells(names: &[&str]) -> Vec<CellId> {
        names.iter().map(|n| n.parse().unwrap()).collect()
    }

    /// The keys each kind of message is allowed on for `cn`, ingress.
    fn ingress(config: &Value, cn: &str, message: &str) -> Vec<String> {
        let acl = &config["access_control"];
        let policy = acl["policies"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["id"] == cn)
            .unwrap_or_else(|| panic!("no policy for {cn}"));
        let mut keys = Vec::new();
        for id in policy["rules"].as_array().unwrap() {
            let rule = acl["rules"]
                .as_array()
                .unwrap()
                .iter()
                .find(|r| &r["id"] == id)
                .unwrap_or_else(|| panic!("{cn}: rule {id} missing"));
            if rule["flows"] == json!(["ingress"])
                && rule["messages"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|m| m == message)
            {
                assert_eq!(rule["permission"], "allow");
                keys.extend(
                    rule["key_exprs"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|k| k.as_str().unwrap().to_string()),
                );
            }
        }
        keys
    }

    #[test]
    fn the_router_config_denies_by_default_and_names_every_subject() {
        let config = router_config(&cells(&["cell-1"]), &["viewer".into()], "/certs");
        let acl = &config["access_control"];
        assert_eq!(acl["default_permission"], "deny");
        let subjects = acl["subjects"].as_array().unwrap();
        let names: Vec<&str> = subjects
            .iter()
            .map(|s| s["cert_common_names"][0].as_str().unwrap())
            .collect();
        assert!(names.contains(&"cell-1-kinematics") && names.contains(&"viewer"));
        assert_eq!(names.len(), 2 + Party::CELL_SERVICES.len());
        let rule_ids: Vec<&str> = acl["rules"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["id"].as_str().unwrap())
            .collect();
        let mut unique = rule_ids.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), rule_ids.len(), "a rule id used twice");
        assert_eq!(
            config["transport"]["link"]["tls"]["root_ca_certificate"],
            "/certs/ca.pem"
        );
    }

    #[test]
    fn no_rule_but_reading_and_presence_allows_a_key_expression() {
        let config = router_config(&cells(&["cell-1", "cell-2"]), &["viewer".into()], "/c");
        for rule in config["access_control"]["rules"].as_array().unwrap() {
            let shared =
                ["forward", "presence", "read-all"].contains(&rule["id"].as_str().unwrap());
            for key in rule["key_exprs"].as_array().unwrap() {
                let key = key.as_str().unwrap();
                assert_eq!(
                    key.contains('*') || key.contains('$'),
                    shared,
                    "{}: {key}",
                    rule["id"]
                );
            }
        }
    }

    #[test]
    fn each_common_name_gets_exactly_its_row_of_the_table() {
        let config = router_config(&cells(&["cell-1", "cell-2"]), &["viewer".into()], "/c");
        let command = "edgetrace/cell/cell-1/arm/command".to_string();
        let estop = "edgetrace/cell/cell-1/arm/estop".to_string();
        assert!(ingress(&config, "cell-1-kinematics", "put").contains(&command));
        assert!(!ingress(&config, "cell-2-kinematics", "put").contains(&command));
        for cn in [
            "cell-1-camera",
            "cell-1-detector",
            "cell-1-arm-driver",
            "viewer",
        ] {
            assert!(!ingress(&config, cn, "put").contains(&command), "{cn}");
        }
        assert_eq!(
            ingress(&config, "gateway", "put"),
            vec![estop, "edgetrace/cell/cell-2/arm/estop".to_string()]
        );
        assert!(ingress(&config, "viewer", "put").is_empty());
        assert!(ingress(&config, "viewer", "query").is_empty());
        assert_eq!(
            ingress(&config, "viewer", "declare_subscriber"),
            vec!["edgetrace/**"]
        );
        assert_eq!(
            ingress(&config, "cell-1-camera", "declare_subscriber"),
            vec!["edgetrace/cell/cell-1/arm/state"]
        );
        assert_eq!(
            ingress(&config, "cell-1-detector", "declare_queryable"),
            vec!["edgetrace/cell/cell-1/detector/method"]
        );
        assert!(
            ingress(&config, "gateway", "query")
                .contains(&"edgetrace/cell/cell-2/trace/start".to_string())
        );
        assert!(
            ingress(&config, "cell-1-kinematics", "query")
                .iter()
                .all(|k| k.ends_with("detector/method"))
        );
        assert_eq!(
            ingress(&config, "cell-1-arm-driver", "liveliness_token"),
            vec!["edgetrace/cell/cell-1/alive/arm-driver"]
        );
    }

    #[test]
    fn a_second_run_keeps_the_ca_and_issues_only_new_certificates_with_private_keys() {
        let dir = tempfile::tempdir().unwrap();
        let ca_dir = tempfile::tempdir().unwrap();
        let args = |cells: &[&str]| CertsArgs {
            out: dir.path().to_path_buf(),
            ca_dir: Some(ca_dir.path().to_path_buf()),
            cells: cells.iter().map(|c| c.to_string()).collect(),
            readers: vec![],
            router_names: vec![],
            gateway_names: vec![],
            days: 365,
            key_owner: None,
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
        assert!(
            !dir.path().join("ca.key").exists(),
            "ca.key left beside the certificates"
        );
        assert!(ca_dir.path().join("ca.key").exists());
        // The CA's folder missing (offline media not inserted): no new CA over the old one's
        // certificates.
        let elsewhere = tempfile::tempdir().unwrap();
        let error = run(CertsArgs {
            ca_dir: Some(elsewhere.path().to_path_buf()),
            ..args(&["cell-1", "cell-3"])
        })
        .unwrap_err()
        .to_string();
        assert!(error.contains("already holds certificates"), "{error}");
        assert!(!elsewhere.path().join("ca.key").exists());
        assert!(!dir.path().join("cell-3-camera.pem").exists());
        let config = std::fs::read_to_string(dir.path().join("zenohd.json5")).unwrap();
        assert!(config.contains("cell-2-arm-driver"));
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            for entry in std::fs::read_dir(dir.path())
                .unwrap()
                .chain(std::fs::read_dir(ca_dir.path()).unwrap())
            {
                let path = entry.unwrap().path();
                if path.extension().is_some_and(|e| e == "key") {
                    let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
                    assert_eq!(mode, 0o600, "{}", path.display());
                }
            }
        }
    }

    #[test]
    fn key_owners_and_validity_are_checked() {
        assert_eq!(parse_owner("10001").unwrap(), (10001, None));
        assert_eq!(parse_owner("10001:20").unwrap(), (10001, Some(20)));
        assert!(parse_owner("edgetrace").is_err());
        assert!(Validity::days_from_now(0).is_err());
        let year = Validity::days_from_now(365).unwrap();
        assert_eq!((year.not_after - year.not_before).whole_days(), 366);
    }
}
