//! The Zenoh keys: `<bridge.key_prefix>/<site>/<topic>`, each site
//! publishing under its own name. docs/wire.md lists them.

use mbfc_protocol::SiteRole;

pub const SERVO_STATE: &str = "servo_state";
pub const SUPERVISOR_STATUS: &str = "supervisor_status";
pub const FORCE_COMMAND: &str = "force_command";
pub const OPERATOR_COMMAND: &str = "operator_command";
/// Each bridge's round-trip requests and its answers to the peer's.
pub const ECHO: &str = "echo";

/// What a site's bridge puts on the network (besides its echo).
pub fn sent_by(role: SiteRole) -> &'static [&'static str] {
    match role {
        SiteRole::Slave => &[SERVO_STATE, SUPERVISOR_STATUS],
        SiteRole::Master => &[FORCE_COMMAND, OPERATOR_COMMAND],
    }
}

/// This site's and the peer's key prefixes.
#[derive(Debug, Clone)]
pub struct Keys {
    own: String,
    peer: String,
    role: SiteRole,
}

impl Keys {
    pub fn new(prefix: &str, role: SiteRole) -> Keys {
        Keys {
            own: format!("{prefix}/{}", role.name()),
            peer: format!("{prefix}/{}", role.other().name()),
            role,
        }
    }

    pub fn own(&self, topic: &str) -> String {
        format!("{}/{topic}", self.own)
    }

    pub fn peer(&self, topic: &str) -> String {
        format!("{}/{topic}", self.peer)
    }

    pub fn own_prefix(&self) -> &str {
        &self.own
    }

    pub fn peer_prefix(&self) -> &str {
        &self.peer
    }

    pub fn peer_wildcard(&self) -> String {
        format!("{}/*", self.peer)
    }

    /// The topic of a key the peer publishes, if this site takes it.
    pub fn suffix_of(&self, key: &str) -> Option<&'static str> {
        let topic = key.strip_prefix(&self.peer)?.strip_prefix('/')?;
        sent_by(self.role.other())
            .iter()
            .chain(std::iter::once(&ECHO))
            .find(|t| **t == topic)
            .copied()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_site_takes_what_the_other_sends() {
        let k = Keys::new("mbfc/lab", SiteRole::Master);
        assert_eq!(k.own(FORCE_COMMAND), "mbfc/lab/master/force_command");
        assert_eq!(k.peer_wildcard(), "mbfc/lab/slave/*");
        assert_eq!(k.suffix_of("mbfc/lab/slave/servo_state"), Some(SERVO_STATE));
        assert_eq!(k.suffix_of("mbfc/lab/slave/echo"), Some(ECHO));
        assert_eq!(k.suffix_of("mbfc/lab/slave/force_command"), None);
        assert_eq!(k.suffix_of("mbfc/lab/slave/new_topic"), None);
        assert_eq!(k.suffix_of("mbfc/other/slave/servo_state"), None);
    }
}
