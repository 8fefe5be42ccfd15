//! Zenoh sessions for the two sides: no scouting (a session talks only to the endpoints it was
//! given), the learner's side listens as a router, a remote group connects as a client.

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

fn endpoint(e: &str) -> Result<String, GatewayError> {
    if !e.contains('/') {
        return Err(GatewayError::Zenoh(format!(
            "endpoint `{e}` is not a Zenoh locator: give e.g. tcp/0.0.0.0:7447 or tcp/HOST:7447"
        )));
    }
    Ok(serde_json_string(e))
}

fn serde_json_string(s: &str) -> String {
    format!("[\"{}\"]", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// The learner side: accepts remote groups on `listen`.
pub fn listen(listen: &str) -> Result<Session, GatewayError> {
    let mut c = base("router")?;
    c.insert_json5("listen/endpoints", &endpoint(listen)?).map_err(zerr("listen/endpoints"))?;
    // Fail at once when the port is taken, rather than retrying in the background.
    c.insert_json5("listen/exit_on_failure", "true").map_err(zerr("listen/exit_on_failure"))?;
    zenoh::open(c).wait().map_err(|e| GatewayError::Zenoh(format!("listening on {listen}: {e}")))
}

/// A remote group: connects to the learner at `connect`, trying again while it is not up yet
/// (for up to `timeout`, or until `stop` is set: `None`); once connected, Zenoh reconnects by
/// itself when the link is lost.
pub fn connect(
    connect: &str,
    timeout: std::time::Duration,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<Option<Session>, GatewayError> {
    let mut c = base("client")?;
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
                return Err(GatewayError::Zenoh(format!(
                    "no learner reachable at {connect} within {} s: {e}",
                    timeout.as_secs()
                )));
            }
            Err(_) => std::thread::sleep(std::time::Duration::from_millis(500)),
        }
    }
}
