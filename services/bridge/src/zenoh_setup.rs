//! The Zenoh session's configuration from `[bridge]`: peer mode, only the
//! configured endpoints (no multicast scouting unless asked), no batching,
//! TLS with mutual authentication for `tls/` endpoints.

use crate::BridgeError;
use crate::settings::{BridgeSettings, TlsFiles};

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| json_string(s)).collect();
    format!("[{}]", quoted.join(", "))
}

/// `s` as a JSON string literal (control characters escaped too).
fn json_string(s: &str) -> String {
    serde_json::Value::from(s).to_string()
}

/// The Zenoh configuration of this site's bridge.
pub fn zenoh_config(b: &BridgeSettings) -> Result<zenoh::Config, BridgeError> {
    let mut z = zenoh::Config::default();
    let mut set = |key: &str, value: String| {
        z.insert_json5(key, &value)
            .map_err(|source| BridgeError::Zenoh {
                what: format!("configure {key} = {value}"),
                source,
            })
    };
    set("mode", json_string("peer"))?;
    set("listen/endpoints", json_list(&b.listen))?;
    set("connect/endpoints", json_list(&b.connect))?;
    set(
        "scouting/multicast/enabled",
        b.multicast_scouting.to_string(),
    )?;
    // Only the endpoints configured: no peer learnt from another.
    set("scouting/gossip/enabled", "false".to_string())?;
    // Each 1 kHz message goes out on its own (batching adds latency at this rate).
    set(
        "transport/link/tx/queue/batching/enabled",
        "false".to_string(),
    )?;
    // The real-time queue holds 2 batches by default: a transmit thread
    // descheduled for 2 ms drops messages (measured on a loaded VM: 7 % of
    // 1 kHz). 16 (the most Zenoh allows) rides out a 16 ms stall; a link
    // that is really congested still drops (CongestionControl::Drop).
    set("transport/link/tx/queue/size/real_time", "16".to_string())?;
    if b.zenoh_lowlatency {
        // It has no priorities: QoS must be off for it.
        set("transport/unicast/lowlatency", "true".to_string())?;
        set("transport/unicast/qos/enabled", "false".to_string())?;
    }
    if let Some(tls) = &b.tls {
        let ca = json_string(&tls.root_ca);
        let cert = json_string(&tls.certificate);
        let key = json_string(&tls.private_key);
        set("transport/link/tls/root_ca_certificate", ca)?;
        set("transport/link/tls/listen_certificate", cert.clone())?;
        set("transport/link/tls/listen_private_key", key.clone())?;
        set("transport/link/tls/connect_certificate", cert)?;
        set("transport/link/tls/connect_private_key", key)?;
        // Each side presents a certificate signed by the CA, and checks the other's.
        set("transport/link/tls/enable_mtls", "true".to_string())?;
        set(
            "transport/link/tls/verify_name_on_connect",
            "true".to_string(),
        )?;
    }
    Ok(z)
}

/// A publisher for a 1 kHz topic: express (no batching wait), real-time
/// priority, and dropped rather than queued when the link is congested.
pub fn realtime_publisher(
    session: &zenoh::Session,
    key: String,
) -> zenoh::Result<zenoh::pubsub::Publisher<'static>> {
    use zenoh::Wait;
    session
        .declare_publisher(key)
        .express(true)
        .priority(zenoh::qos::Priority::RealTime)
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .wait()
}

/// TLS files must exist and be readable before Zenoh is asked to use them
/// (its own error does not name the setting).
pub fn check_tls_files(tls: Option<&TlsFiles>) -> Result<(), BridgeError> {
    let Some(tls) = tls else {
        return Ok(());
    };
    for (field, path) in [
        ("bridge.tls_root_ca", &tls.root_ca),
        ("bridge.tls_certificate", &tls.certificate),
        ("bridge.tls_private_key", &tls.private_key),
    ] {
        match std::fs::read_to_string(path) {
            Ok(text) if text.contains("-----BEGIN ") => {}
            Ok(_) => {
                return Err(BridgeError::Tls {
                    field,
                    path: path.clone(),
                    source: crate::settings::TlsFileError::NotPem,
                });
            }
            Err(e) => {
                return Err(BridgeError::Tls {
                    field,
                    path: path.clone(),
                    source: e.into(),
                });
            }
        }
    }
    Ok(())
}

/// Size Zenoh's runtimes (unless `ZENOH_RUNTIME` is already set).
pub fn set_runtime_env(b: &BridgeSettings) {
    if std::env::var_os(zenoh_runtime_var()).is_none() && !b.zenoh_runtime.is_empty() {
        // SAFETY: called before the bridge starts any thread (and before
        // Zenoh reads it), so nothing reads the environment concurrently.
        unsafe { std::env::set_var(zenoh_runtime_var(), &b.zenoh_runtime) };
    }
}

fn zenoh_runtime_var() -> &'static str {
    "ZENOH_RUNTIME"
}
