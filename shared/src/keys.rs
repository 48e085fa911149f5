//! The zenoh key space, built in one place.
//!
//! ```text
//! follow/<robot>/stereo              StereoFrame        robot-agent -> perception-server
//! follow/<robot>/target              TargetEstimate     perception-server -> robot-agent
//! follow/<robot>/status              RobotStatus        robot-agent, 10 Hz
//! follow/<robot>/cmd                 Command            operators -> robot-agent, perception-server
//! follow/<robot>/telemetry/<node>    Telemetry          every node, ~1 Hz
//! follow/<robot>/alive/<node>        liveliness token   every node
//! follow/<robot>/people             PeopleFrame (JSON) perception-server -> consoles
//! follow/<robot>/json/<stream...>    JSON view          beside every binary stream (see `tap`)
//! follow/<robot>/enroll              queryable          perception-server (live enrolment)
//! follow/_servers/alive/<server>     liveliness token   every perception server (scale-out)
//! follow/_servers/serving/<s>/<r>    liveliness token   per robot a server serves
//! ```
//!
//! The `json/` mirror keys carry the same messages as `application/json`, so
//! taps nobody here wrote (zenoh-cli, the REST plugin) can read every stream:
//! `zenoh subscribe -k 'follow/*/json/**' --decoder json`. Robot ids starting
//! with `_` are reserved for fleet-wide keys such as `_servers`.

use std::fmt;

/// Root of every key.
pub const ROOT: &str = "follow";

/// Why a robot or node name cannot be used in a key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid {what} {name:?}: use 1-64 characters from [A-Za-z0-9_-]")]
pub struct InvalidName {
    /// `robot id` or `node name`.
    pub what: &'static str,
    /// The rejected name.
    pub name: String,
}

/// Checks a robot id or node name: one key chunk, no wildcards or separators.
pub fn validate_name(what: &'static str, name: &str) -> Result<(), InvalidName> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if ok {
        Ok(())
    } else {
        Err(InvalidName {
            what,
            name: name.to_string(),
        })
    }
}

/// The keys of one robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotKeys {
    robot_id: String,
}

impl RobotKeys {
    /// Keys for `robot_id`, which must be a valid key chunk not starting
    /// with `_` (reserved for fleet-wide keys).
    pub fn new(robot_id: &str) -> Result<Self, InvalidName> {
        validate_name("robot id", robot_id)?;
        if robot_id.starts_with('_') {
            return Err(InvalidName {
                what: "robot id",
                name: robot_id.to_string(),
            });
        }
        Ok(Self {
            robot_id: robot_id.to_string(),
        })
    }

    /// The robot id.
    pub fn robot_id(&self) -> &str {
        &self.robot_id
    }

    fn key(&self, leaf: impl fmt::Display) -> String {
        format!("{ROOT}/{}/{leaf}", self.robot_id)
    }

    /// `follow/<robot>/stereo`
    pub fn stereo(&self) -> String {
        self.key("stereo")
    }
    /// `follow/<robot>/target`
    pub fn target(&self) -> String {
        self.key("target")
    }
    /// `follow/<robot>/status`
    pub fn status(&self) -> String {
        self.key("status")
    }
    /// `follow/<robot>/cmd`
    pub fn cmd(&self) -> String {
        self.key("cmd")
    }
    /// `follow/<robot>/telemetry/<node>`
    pub fn telemetry(&self, node: &str) -> Result<String, InvalidName> {
        validate_name("node name", node)?;
        Ok(self.key(format_args!("telemetry/{node}")))
    }
    /// `follow/<robot>/alive/<node>`
    pub fn alive(&self, node: &str) -> Result<String, InvalidName> {
        validate_name("node name", node)?;
        Ok(self.key(format_args!("alive/{node}")))
    }
    /// `follow/<robot>/preview`: the perception server's annotated JPEG (`image/jpeg`).
    pub fn preview(&self) -> String {
        self.key("preview")
    }
    /// `follow/<robot>/people`: the people of each processed frame
    /// (`application/json`, [`crate::people::PeopleFrame`]).
    pub fn people(&self) -> String {
        self.key("people")
    }
    /// `follow/<robot>/enroll`: the perception server's enrolment queryable.
    pub fn enroll(&self) -> String {
        self.key("enroll")
    }
    /// `follow/<robot>/json/**`: every JSON mirror of this robot.
    pub fn json_all(&self) -> String {
        self.key(format_args!("{JSON_CHUNK}/**"))
    }
}

/// The key chunk after the robot id under which JSON mirrors live.
pub const JSON_CHUNK: &str = "json";

/// Key chunk of the fleet-wide server liveliness space (not a robot id:
/// robot ids may not start with `_`).
pub const SERVERS_CHUNK: &str = "_servers";

/// The JSON mirror of a stream key: `follow/<robot>/<rest>` becomes
/// `follow/<robot>/json/<rest>`. `None` for keys outside our key space and
/// for keys that already are mirrors.
pub fn json_mirror(key: &str) -> Option<String> {
    let robot = robot_of(key)?;
    let rest = key
        .strip_prefix(ROOT)?
        .strip_prefix('/')?
        .strip_prefix(robot)?
        .strip_prefix('/')?;
    if rest.is_empty() || rest == JSON_CHUNK || rest.starts_with(&format!("{JSON_CHUNK}/")) {
        return None;
    }
    Some(format!("{ROOT}/{robot}/{JSON_CHUNK}/{rest}"))
}

/// `follow/*/json/**`: the JSON mirrors of every robot.
pub fn all_json() -> String {
    format!("{ROOT}/*/{JSON_CHUNK}/**")
}

/// `follow/_servers/alive/<server>`: liveliness token of one perception server.
pub fn server_alive(server_id: &str) -> Result<String, InvalidName> {
    validate_name("server id", server_id)?;
    Ok(format!("{ROOT}/{SERVERS_CHUNK}/alive/{server_id}"))
}

/// `follow/_servers/alive/*`: liveliness of every perception server.
pub fn all_servers_alive() -> String {
    format!("{ROOT}/{SERVERS_CHUNK}/alive/*")
}

/// The server id in a key built by [`server_alive`].
pub fn server_of(key: &str) -> Option<&str> {
    let id = key
        .strip_prefix(ROOT)?
        .strip_prefix('/')?
        .strip_prefix(SERVERS_CHUNK)?
        .strip_prefix("/alive/")?;
    validate_name("server id", id).ok().map(|()| id)
}

/// `follow/_servers/serving/<server>/<robot>`: the token a server holds
/// for each robot it serves, so taps (and tests) see who serves whom.
pub fn serving(server_id: &str, robot: &RobotKeys) -> Result<String, InvalidName> {
    validate_name("server id", server_id)?;
    Ok(format!(
        "{ROOT}/{SERVERS_CHUNK}/serving/{server_id}/{}",
        robot.robot_id()
    ))
}

/// `follow/_servers/serving/**`: every server's serving tokens.
pub fn all_serving() -> String {
    format!("{ROOT}/{SERVERS_CHUNK}/serving/**")
}

/// `follow/*/enroll`: every robot's enrolment queryable.
pub fn all_enroll() -> String {
    format!("{ROOT}/*/enroll")
}

/// `follow/*/cmd`: every robot's commands.
pub fn all_cmd() -> String {
    format!("{ROOT}/*/cmd")
}

/// `follow/*/stereo`: stereo frames of every robot (the server subscribes to this).
pub fn all_stereo() -> String {
    format!("{ROOT}/*/stereo")
}

/// `follow/*/alive/<node>`: liveliness of a node kind on every robot.
pub fn all_alive(node: &str) -> String {
    format!("{ROOT}/*/alive/{node}")
}

/// `follow/**`: everything.
pub fn everything() -> String {
    format!("{ROOT}/**")
}

/// The robot id in a key of our key space (`follow/<robot>/...`).
pub fn robot_of(key: &str) -> Option<&str> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    let robot = rest.split('/').next()?;
    if robot.starts_with('_') {
        return None;
    }
    validate_name("robot id", robot).ok().map(|()| robot)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_follow_the_documented_layout() {
        let keys = RobotKeys::new("p3at-1").unwrap();
        assert_eq!(keys.stereo(), "follow/p3at-1/stereo");
        assert_eq!(keys.target(), "follow/p3at-1/target");
        assert_eq!(keys.status(), "follow/p3at-1/status");
        assert_eq!(keys.cmd(), "follow/p3at-1/cmd");
        assert_eq!(keys.people(), "follow/p3at-1/people");
        assert_eq!(
            keys.telemetry("robot-agent").unwrap(),
            "follow/p3at-1/telemetry/robot-agent"
        );
        assert_eq!(
            keys.alive("perception-server").unwrap(),
            "follow/p3at-1/alive/perception-server"
        );
    }

    #[test]
    fn names_with_wildcards_or_separators_are_refused() {
        for bad in ["", "a/b", "*", "**", "a b", "é", &"x".repeat(65)] {
            assert!(RobotKeys::new(bad).is_err(), "{bad:?} accepted");
        }
        let keys = RobotKeys::new("r1").unwrap();
        assert!(keys.alive("a/b").is_err());
    }

    #[test]
    fn robot_is_recovered_from_a_key() {
        assert_eq!(robot_of("follow/r7/stereo"), Some("r7"));
        assert_eq!(robot_of("follow/r7"), Some("r7"));
        assert_eq!(robot_of("other/r7/stereo"), None);
        assert_eq!(robot_of("followx/r7/stereo"), None);
        assert_eq!(robot_of("follow/_servers/alive/s1"), None);
    }

    #[test]
    fn json_mirrors_sit_under_the_robot_and_are_not_mirrored_again() {
        let keys = RobotKeys::new("r1").unwrap();
        assert_eq!(
            json_mirror(&keys.stereo()).as_deref(),
            Some("follow/r1/json/stereo")
        );
        assert_eq!(
            json_mirror(&keys.telemetry("robot-agent").unwrap()).as_deref(),
            Some("follow/r1/json/telemetry/robot-agent")
        );
        assert_eq!(json_mirror("follow/r1/json/stereo"), None);
        assert_eq!(json_mirror("follow/r1"), None);
        assert_eq!(json_mirror("other/r1/stereo"), None);
        assert_eq!(keys.json_all(), "follow/r1/json/**");
        assert_eq!(all_json(), "follow/*/json/**");
    }

    #[test]
    fn server_liveliness_keys_round_trip_and_reserve_the_underscore() {
        let key = server_alive("ws-a").unwrap();
        assert_eq!(key, "follow/_servers/alive/ws-a");
        assert_eq!(server_of(&key), Some("ws-a"));
        assert_eq!(server_of("follow/r1/alive/ws-a"), None);
        assert!(server_alive("a/b").is_err());
        assert!(RobotKeys::new("_servers").is_err());
        assert_eq!(all_servers_alive(), "follow/_servers/alive/*");
    }

    #[test]
    fn enrolment_command_and_serving_keys() {
        let r1 = RobotKeys::new("r1").unwrap();
        assert_eq!(r1.enroll(), "follow/r1/enroll");
        assert_eq!(all_enroll(), "follow/*/enroll");
        assert_eq!(all_cmd(), "follow/*/cmd");
        assert_eq!(
            serving("ws-a", &r1).unwrap(),
            "follow/_servers/serving/ws-a/r1"
        );
        assert!(serving("a/b", &r1).is_err());
        assert_eq!(all_serving(), "follow/_servers/serving/**");
    }
}
