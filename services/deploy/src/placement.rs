//! Which host runs which process, and so which topics cross between hosts: worked out
//! from the topic table's publishers and subscribers and the launch file's placement,
//! never kept by hand (docs/launch.md, "Hosts"). No launch-file parsing here, so that
//! the launch file can hold these types.
//!
//! The tools (`vg run`, `vg view`, `vg record`, `vg trace`, `vg topic`) run on the
//! launch file's `operator` host. `vg replay`, which stands in for the robot's own
//! publishers, feeds the host it runs on only: it moves no topic across.

use std::collections::BTreeMap;

use serde::Deserialize;
use vg_interfaces::topics;

/// A `[host.NAME]` table: how that host's bridge reaches the others.
#[derive(Debug, Clone, PartialEq, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostSpec {
    /// Zenoh endpoints this host's bridge listens on.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Zenoh endpoints this host's bridge connects to.
    #[serde(default)]
    pub connect: Vec<String>,
    /// Zenoh mode: `peer` (default) or `client`.
    pub zenoh_mode: Option<String>,
    /// A Zenoh configuration file (JSON5) the bridge starts from.
    pub zenoh_config: Option<String>,
    /// Further Zenoh keys and their values (`"transport/link/tx/lease" = 2000`).
    #[serde(default)]
    pub zenoh: BTreeMap<String, toml::Value>,
}

/// The tool that moves no topic across (it feeds the host it runs on).
const REPLAY: &str = "vg replay";

/// The port the first host's bridge listens on by default (Zenoh's own).
pub const DEFAULT_PORT: u16 = 7447;

/// What one host's bridge carries.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Crossing {
    /// Topics this host publishes and another host subscribes to.
    pub send: Vec<&'static str>,
    /// Topics another host publishes and this one subscribes to.
    pub receive: Vec<&'static str>,
    /// `serve`, `forward` or `none` (vg-bridge's `--control`).
    pub control: &'static str,
}

/// Which host each process of the table runs on: its exec's name → the hosts that run
/// a process of that exec. Tools are on the operator host.
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// (exec file name, host) of every process.
    pub processes: Vec<(String, String)>,
    /// The host the tools run on.
    pub operator: String,
}

impl Placement {
    /// Whether `who` (a name of the topic table: an exec, or a tool `vg …`) runs on
    /// `host`.
    fn on(&self, who: &str, host: &str) -> bool {
        if who == REPLAY {
            return false;
        }
        if who.starts_with("vg ") {
            return host == self.operator;
        }
        self.processes.iter().any(|(e, h)| e == who && h == host)
    }

    /// Whether `who` runs on a host other than `host`.
    fn elsewhere(&self, who: &str, host: &str) -> bool {
        if who == REPLAY {
            return false;
        }
        if who.starts_with("vg ") {
            return host != self.operator;
        }
        self.processes.iter().any(|(e, h)| e == who && h != host)
    }

    /// What `host`'s bridge sends and receives.
    pub fn crossing(&self, host: &str) -> Crossing {
        let mut c = Crossing {
            control: "none",
            ..Crossing::default()
        };
        for t in topics::TABLE {
            let here_pub = t.publishers.iter().any(|p| self.on(p, host));
            let here_sub = t.subscribers.iter().any(|s| self.on(s, host));
            let there_pub = t.publishers.iter().any(|p| self.elsewhere(p, host));
            let there_sub = t.subscribers.iter().any(|s| self.elsewhere(s, host));
            // A topic may cross both ways (each host's own samples): a bridge never sends
            // back what it republished.
            if here_pub && there_sub {
                c.send.push(t.name);
            }
            if there_pub && here_sub {
                c.receive.push(t.name);
            }
        }
        let serves = |h: &str| {
            topics::SIM_CONTROL_SERVERS
                .iter()
                .any(|s| self.processes.iter().any(|(e, ph)| e == s && ph == h))
        };
        let asks_here = topics::SIM_CONTROL_CLIENTS.iter().any(|c| self.on(c, host));
        let asks_elsewhere = topics::SIM_CONTROL_CLIENTS
            .iter()
            .any(|c| self.elsewhere(c, host));
        let served_elsewhere = self.processes.iter().any(|(_, h)| h != host && serves(h));
        c.control = if serves(host) && asks_elsewhere {
            "serve"
        } else if !serves(host) && asks_here && served_elsewhere {
            "forward"
        } else {
            "none"
        };
        c
    }
}

/// The name of a host's bus space when `vg run` or `vg launch` runs several hosts on one
/// machine (see `vg_node::bus::SPACE_ENV`): the deployment prefix's fingerprint and the
/// host (its fingerprint when longer than 7), at most 16 characters.
pub fn space_name(prefix: &str, host: &str) -> String {
    let host = if host.len() <= 7 {
        host.to_owned()
    } else {
        format!("{:07x}", fnv(host) & 0x0fff_ffff)
    };
    format!("{:08x}-{host}", fnv(prefix))
}

fn fnv(s: &str) -> u32 {
    s.bytes().fold(0x811c_9dc5u32, |h, b| {
        (h ^ u32::from(b)).wrapping_mul(0x0100_0193)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_hosts() -> Placement {
        Placement {
            processes: [
                ("vg-driver-sim", "robot"),
                ("vg-unwarp", "robot"),
                ("vg-homing", "robot"),
                ("vg-graph", "base"),
            ]
            .iter()
            .map(|(e, h)| ((*e).to_owned(), (*h).to_owned()))
            .collect(),
            operator: "base".into(),
        }
    }

    #[test]
    fn what_crosses_follows_from_the_table_and_the_placement() {
        let p = two_hosts();
        let robot = p.crossing("robot");
        // The graph and the tools on the base need what the robot's stages publish.
        assert_eq!(
            robot.send,
            [
                topics::CAMERA_FRAME.name,
                topics::VISION_RING.name,
                topics::HOMING_VECTOR.name,
                topics::ROBOT_SENSORS.name,
                topics::SIM_POSE.name,
                topics::DIAGNOSTICS.name
            ]
        );
        // Homing needs the graph's goals; the simulator its wheel commands.
        assert_eq!(
            robot.receive,
            [topics::HOMING_GOAL.name, topics::ROBOT_MOTION.name]
        );
        assert_eq!(robot.control, "serve");
        let base = p.crossing("base");
        assert_eq!(base.send, robot.receive);
        assert_eq!(base.receive, robot.send);
        assert_eq!(base.control, "forward");
        // graph/event, graph/command and graph/trial stay on the base.
        for t in [
            topics::GRAPH_EVENT.name,
            topics::GRAPH_COMMAND.name,
            topics::GRAPH_TRIAL.name,
        ] {
            assert!(!base.send.contains(&t) && !base.receive.contains(&t), "{t}");
        }
    }

    #[test]
    fn one_host_needs_no_bridge() {
        let mut p = two_hosts();
        for (_, h) in &mut p.processes {
            *h = "base".into();
        }
        let c = p.crossing("base");
        assert!(c.send.is_empty() && c.receive.is_empty(), "{c:?}");
        assert_eq!(c.control, "none");
    }

    #[test]
    fn tools_on_the_robot_pull_the_graphs_topics_across() {
        let mut p = two_hosts();
        p.operator = "robot".into();
        let robot = p.crossing("robot");
        assert!(robot.receive.contains(&topics::GRAPH_EVENT.name));
        assert!(robot.send.contains(&topics::GRAPH_COMMAND.name));
        assert_eq!(robot.control, "none");
        assert_eq!(p.crossing("base").control, "none");
    }

    #[test]
    fn space_names_are_valid_and_distinct() {
        let a = space_name("vg-root-run42", "robot");
        assert!(a.ends_with("-robot") && a.len() == 14, "{a}");
        assert!(vg_node::bus::valid_space(&a));
        let long = space_name(&"x/y.".repeat(30), "a-long-host-name");
        assert!(vg_node::bus::valid_space(&long), "{long}");
        assert_ne!(space_name("p", "robot"), space_name("p", "base"));
        assert_ne!(space_name("p1", "h"), space_name("p2", "h"));
    }
}
