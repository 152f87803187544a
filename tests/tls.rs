//! TLS with mutual authentication through the deployment's router
//! (`petrel-router -c deploy/router.json5` listening on a `tls/` endpoint):
//! a test CA and per-role certificates made here with rcgen (nothing
//! committed), the access control keyed on the certificates' common names
//! together with the user names (a TLS session is a role only when both
//! agree), and sessions without a certificate of the CA refused — checked by whether messages pass, not by whether `open()`
//! returned (a session whose handshake failed can still open).

use petrel_system_tests::{deployment_router, free_port, Procs};
use rcgen::{BasicConstraints, CertificateParams, DnType, IsCa, Issuer, KeyPair, KeyUsagePurpose};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use zenoh::Session;

/// A certificate authority that issues certificates into a directory.
struct Ca {
    dir: PathBuf,
    name: String,
    issuer: Issuer<'static, KeyPair>,
    cert: PathBuf,
}

/// A certificate and its key, as files.
#[derive(Clone)]
struct Identity {
    cert: PathBuf,
    key: PathBuf,
}

impl Ca {
    fn new(dir: &Path, name: &str) -> Ca {
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params
            .distinguished_name
            .push(DnType::CommonName, format!("{name} test CA"));
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let key = KeyPair::generate().unwrap();
        let cert = params.self_signed(&key).unwrap();
        let path = dir.join(format!("{name}-ca.pem"));
        std::fs::write(&path, cert.pem()).unwrap();
        Ca {
            dir: dir.to_path_buf(),
            name: name.to_string(),
            issuer: Issuer::new(params, key),
            cert: path,
        }
    }

    /// A certificate for `common_name`, valid for localhost.
    fn issue(&self, common_name: &str) -> Identity {
        let mut params = CertificateParams::new(vec!["localhost".to_string(), "127.0.0.1".to_string()]).unwrap();
        params.distinguished_name.push(DnType::CommonName, common_name);
        let key = KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, &self.issuer).unwrap();
        let id = Identity {
            cert: self.dir.join(format!("{}-{common_name}.pem", self.name)),
            key: self.dir.join(format!("{}-{common_name}.key", self.name)),
        };
        std::fs::write(&id.cert, cert.pem()).unwrap();
        std::fs::write(&id.key, key.serialize_pem()).unwrap();
        id
    }
}

fn quoted(p: &Path) -> String {
    format!("\"{}\"", p.display())
}

/// A client session of the TLS router at `port`: user `user`, trusting
/// `ca`, presenting `id` (or no certificate).
async fn session(port: u16, user: &str, ca: &Path, id: Option<&Identity>) -> Option<Session> {
    let mut cfg = vec![
        format!("transport/auth/usrpwd/user:\"{user}\""),
        format!("transport/auth/usrpwd/password:\"{user}-secret\""),
        format!("transport/link/tls/root_ca_certificate:{}", quoted(ca)),
        "transport/link/tls/enable_mtls:true".to_string(),
    ];
    if let Some(id) = id {
        cfg.push(format!("transport/link/tls/connect_certificate:{}", quoted(&id.cert)));
        cfg.push(format!("transport/link/tls/connect_private_key:{}", quoted(&id.key)));
    }
    let args = petrel_service::ZenohArgs {
        mode: Some(petrel_service::Mode::Client),
        connect: vec![format!("tls/localhost:{port}")],
        cfg,
        ..Default::default()
    };
    petrel_service::open(&args).await.ok()
}

/// Whether a put on `key` from `from` reaches `to`'s subscriber (tried
/// every 50 ms for 2 s: a new session's routes take a moment, a refused put
/// is refused every time).
async fn passes(from: Option<&Session>, to: &Session, key: &str) -> bool {
    let Some(from) = from else { return false };
    let sub = to.declare_subscriber(key).await.unwrap();
    let tag = format!("{key} at {:?}", Instant::now()).into_bytes();
    let deadline = Instant::now() + Duration::from_secs(2);
    while Instant::now() < deadline {
        let _ = from.put(key, tag.clone()).await;
        let until = tokio::time::Instant::now() + Duration::from_millis(50);
        while let Ok(Ok(s)) = tokio::time::timeout_at(until, sub.recv_async()).await {
            if s.payload().to_bytes().as_ref() == tag.as_slice() {
                return true;
            }
        }
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn tls_with_mutual_authentication_admits_only_the_cas_certificates_and_keys_the_acl_on_their_names() {
    let dir = tempfile::tempdir().unwrap();
    let ca = Ca::new(dir.path(), "petrel");
    let stranger_ca = Ca::new(dir.path(), "stranger");
    let router = ca.issue("router");
    let port = free_port();
    let mut procs = Procs::default();
    let flags = [
        "--tls-ca".as_ref(),
        ca.cert.as_os_str(),
        "--tls-cert".as_ref(),
        router.cert.as_os_str(),
        "--tls-key".as_ref(),
        router.key.as_os_str(),
    ];
    deployment_router(&mut procs, &format!("tls/localhost:{port}"), port, &flags);

    let edge = session(port, "edge", &ca.cert, Some(&ca.issue("edge")))
        .await
        .expect("the edge's session with the CA's certificate");
    let operator = session(port, "operator", &ca.cert, Some(&ca.issue("operator"))).await;
    let sampler = session(port, "sampler", &ca.cert, Some(&ca.issue("sampler"))).await;
    // Messages pass over TLS, and the access control still holds.
    assert!(
        passes(operator.as_ref(), &edge, "petrel/d1/goal").await,
        "the operator's goal did not pass"
    );
    assert!(
        passes(sampler.as_ref(), &edge, "petrel/d1/plan").await,
        "the sampler's plan did not pass"
    );
    assert!(
        !passes(sampler.as_ref(), &edge, "petrel/d1/goal").await,
        "the sampler set a goal"
    );
    // Keyed on the certificate too: the operator's password with a relay's
    // certificate is no role at all, so nothing it sends passes.
    let relay_cert = ca.issue("relay");
    let mixed = session(port, "operator", &ca.cert, Some(&relay_cert)).await;
    assert!(
        !passes(mixed.as_ref(), &edge, "petrel/d1/goal").await,
        "a relay's certificate set a goal with the operator's password"
    );
    assert!(
        !passes(mixed.as_ref(), &edge, "petrel/d1/state/raw").await,
        "a session whose name and certificate disagree published"
    );
    let relay = session(port, "relay", &ca.cert, Some(&relay_cert)).await;
    assert!(
        passes(relay.as_ref(), &edge, "petrel/d1/state/raw").await,
        "the relay, name and certificate agreeing, could not publish"
    );

    // Strangers: a certificate of another CA, or none. Whatever `open()`
    // said, nothing they send arrives and nothing reaches them.
    let stranger = session(port, "operator", &ca.cert, Some(&stranger_ca.issue("operator"))).await;
    let anonymous = session(port, "operator", &ca.cert, None).await;
    for (who, s) in [("another CA's certificate", &stranger), ("no certificate", &anonymous)] {
        assert!(
            !passes(s.as_ref(), &edge, "petrel/d1/goal").await,
            "a session with {who} set a goal"
        );
        if let Some(s) = s {
            assert!(
                !passes(operator.as_ref(), s, "petrel/d1/plan").await,
                "a session with {who} received the bus's messages"
            );
        }
    }
    // Trusting another CA, a client does not take the router's certificate.
    let fooled = session(
        port,
        "operator",
        &stranger_ca.cert,
        Some(&stranger_ca.issue("operator")),
    )
    .await;
    assert!(!passes(fooled.as_ref(), &edge, "petrel/d1/goal").await);
    for s in [Some(edge), operator, sampler, mixed, relay, stranger, anonymous, fooled]
        .into_iter()
        .flatten()
    {
        let _ = s.close().await;
    }
}
