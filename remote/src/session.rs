//! Zenoh sessions for the two sides: no scouting (a session talks only to the endpoints it was
//! given), the learner's side listens as a router, a remote group connects as a client. A
//! `tls/` locator needs the run's credentials ([`crate::tls`]) on both sides; a `tcp/` one warns
//! that its traffic is in clear text.

use crate::{GatewayError, zerr};
use zenoh::{Config, Session, Wait};

fn base(mode: &str) -> Result<Config, GatewayError> {
    let mut c = Config::default();
    let set = |c: &mut Config, k: &str, v: &str| c.insert_json5(k, v).map_err(zerr(k));
    set(&mut c, "mode", &format!("\"{mode}\""))?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    Ok(c)
}

/// The TLS settings of a `tls/` locator (none for `tcp/`), or an error when a `tls/` locator has
/// no credentials.
fn secure(
    c: &mut Config,
    locator: &str,
    tls: Option<Result<Vec<(String, String)>, GatewayError>>,
) -> Result<(), GatewayError> {
    match (crate::tls::is_tls(locator), tls) {
        (true, Some(settings)) => {
            for (k, v) in settings? {
                let key = format!("transport/link/tls/{k}");
                c.insert_json5(&key, &v).map_err(zerr(&key))?;
            }
            Ok(())
        }
        (true, None) => Err(GatewayError::Credentials(format!("{locator} needs the run's TLS credentials"))),
        (false, _) => {
            tracing::warn!(
                "{locator}: the run's traffic, its secret included, crosses the network in clear text; use a tls/ locator where the network is not trusted"
            );
            Ok(())
        }
    }
}

fn endpoint(e: &str) -> Result<String, GatewayError> {
    if !e.contains('/') {
        return Err(GatewayError::Zenoh(format!(
            "endpoint `{e}` is not a Zenoh locator: give e.g. tls/0.0.0.0:7447 or tcp/HOST:7447"
        )));
    }
    Ok(format!("[{}]", json_string(e)))
}

/// `s` as a JSON5 string.
pub(crate) fn json_string(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// The learner side: accepts remote groups on `listen`; a `tls/` locator with the certificates of
/// the run's `tls_dir` (mutual authentication).
pub fn listen(listen: &str, tls_dir: Option<&std::path::Path>) -> Result<Session, GatewayError> {
    let mut c = base("router")?;
    secure(&mut c, listen, tls_dir.map(crate::tls::listen_settings))?;
    c.insert_json5("listen/endpoints", &endpoint(listen)?).map_err(zerr("listen/endpoints"))?;
    // Fail at once when the port is taken, rather than retrying in the background.
    c.insert_json5("listen/exit_on_failure", "true").map_err(zerr("listen/exit_on_failure"))?;
    zenoh::open(c).wait().map_err(|e| GatewayError::Zenoh(format!("listening on {listen}: {e}")))
}

/// A remote group: connects to the learner at `connect` (a `tls/` locator with the actor-host
/// folder `credentials`), trying again while it is not up yet (for up to `timeout`, or until
/// `stop` is set: `None`); once connected, Zenoh reconnects by itself when the link is lost.
pub fn connect(
    connect: &str,
    credentials: Option<&std::path::Path>,
    timeout: std::time::Duration,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Option<Session>, GatewayError> {
    let mut c = base("client")?;
    secure(&mut c, connect, credentials.map(crate::tls::connect_settings))?;
    c.insert_json5("connect/endpoints", &endpoint(connect)?).map_err(zerr("connect/endpoints"))?;
    c.insert_json5("connect/timeout_ms", "0").map_err(zerr("connect/timeout_ms"))?;
    let start = std::time::Instant::now();
    loop {
        if stop.load(std::sync::atomic::Ordering::Relaxed) {
            return Ok(None);
        }
        match zenoh::open(c.clone()).wait() {
            Ok(s) => return Ok(Some(s)),
            Err(e) if start.elapsed() >= timeout => {
                // A refused handshake looks like no learner from this side.
                let hint = match credentials {
                    Some(d) => format!(
                        " (or it refused this host's certificate: {} must be a copy of the run's tls/actor-host folder, not expired)",
                        d.display()
                    ),
                    None => String::new(),
                };
                return Err(GatewayError::Zenoh(format!(
                    "no learner reachable at {connect} within {} s{hint}: {e}",
                    timeout.as_secs()
                )));
            }
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(500)),
        }
    }
}
