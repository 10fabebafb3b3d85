//! Deployments across hosts (docs/launch.md, "Hosts"): the processes each host runs,
//! its bridge with the topics that cross ([`crate::placement`]) and its endpoints.

use std::collections::BTreeMap;

use vg_node::process::input;

use crate::launch::{Launch, ProcessCommand, Restart, Values};
pub use crate::placement::{Crossing, DEFAULT_PORT, HostSpec, Placement, space_name};

/// Which hosts one `vg launch` or `vg run` starts, and the Zenoh endpoints given on its
/// command line.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct HostStart {
    /// Only this host's share (`--host`); `None`: every host, each in a bus space of
    /// its own on this machine.
    pub only: Option<String>,
    /// `--zenoh-listen`: the started host's (every host: the first's).
    pub listen: Vec<String>,
    /// `--zenoh-connect`: the started host's (every host: the others').
    pub connect: Vec<String>,
    /// `--zenoh-prefix`: the prefix of the Zenoh keys, the same on every host (default
    /// the deployment's `--prefix`, which then must be the same on every host too).
    pub key_prefix: Option<String>,
}

/// The processes to start for `start`, each host's bridge included: the launch file's
/// commands of the hosts started, in their bus spaces when several run here, each
/// host's bridge after its processes. A launch file without hosts gives its commands
/// unchanged (and `--host` is an input error).
pub fn commands(
    launch: &Launch,
    values: &Values,
    start: &HostStart,
) -> anyhow::Result<Vec<ProcessCommand>> {
    let path = launch.path.display();
    let hosts = launch.file.hosts();
    let all = launch.commands(values);
    let Some(placement) = launch.file.placement() else {
        if let Some(h) = &start.only {
            return Err(input(format!(
                "--host {h}: {path} places no process on a host"
            )));
        }
        if !start.listen.is_empty() || !start.connect.is_empty() {
            return Err(input(format!(
                "--zenoh-listen/--zenoh-connect: {path} places no process on a host (there is no bridge)"
            )));
        }
        return Ok(all);
    };
    if let Some(h) = &start.only
        && !hosts.contains(h)
    {
        return Err(input(format!(
            "--host {h}: {path} names the hosts {}",
            hosts.join(", ")
        )));
    }
    let endpoints = endpoints(launch, start)?;
    let bridge = crate::launch::find_exec(crate::launch::BRIDGE).ok_or_else(|| {
        input(format!(
            "{} not found next to vg or on PATH (a launch file across hosts needs it)",
            crate::launch::BRIDGE
        ))
    })?;
    let mut out = Vec::new();
    for host in &hosts {
        if start.only.as_ref().is_some_and(|h| h != host) {
            continue;
        }
        let space = start
            .only
            .is_none()
            .then(|| space_name(&values.prefix, host));
        for (spec, command) in launch.file.process.iter().zip(&all) {
            if spec.host.as_deref() == Some(host.as_str()) {
                out.push(ProcessCommand {
                    space: space.clone(),
                    ..command.clone()
                });
            }
        }
        let c = placement.crossing(host);
        if c.send.is_empty() && c.receive.is_empty() && c.control == "none" {
            continue;
        }
        let spec = launch.file.host.get(host).cloned().unwrap_or_default();
        let (listen, connect) = endpoints.get(host).cloned().unwrap_or_default();
        let mut args = vec![
            "--prefix".to_owned(),
            values.prefix.clone(),
            "--key-prefix".to_owned(),
            start
                .key_prefix
                .clone()
                .unwrap_or_else(|| values.prefix.clone()),
            "--host".to_owned(),
            host.clone(),
            "--control".to_owned(),
            c.control.to_owned(),
        ];
        if !c.send.is_empty() {
            args.extend(["--send".to_owned(), c.send.join(",")]);
        }
        if !c.receive.is_empty() {
            args.extend(["--receive".to_owned(), c.receive.join(",")]);
        }
        for e in listen {
            args.extend(["--zenoh-listen".to_owned(), e]);
        }
        for e in connect {
            args.extend(["--zenoh-connect".to_owned(), e]);
        }
        if let Some(m) = &spec.zenoh_mode {
            args.extend(["--zenoh-mode".to_owned(), m.clone()]);
        }
        if let Some(f) = &spec.zenoh_config {
            args.extend(["--zenoh-config".to_owned(), f.clone()]);
        }
        for (k, v) in &spec.zenoh {
            let json = serde_json::to_string(v)
                .map_err(|e| input(format!("{path}: [host.{host}.zenoh] {k}: {e}")))?;
            args.extend(["--zenoh-set".to_owned(), format!("{k}={json}")]);
        }
        // The bridge checks its flags and Zenoh settings now, before anything starts
        // (a bad Zenoh key is an input error here, with no earlier output removed).
        let checked = std::process::Command::new(&bridge)
            .args(&args)
            .arg("--check")
            .output()
            .map_err(|e| input(format!("{}: cannot start: {e}", bridge.display())))?;
        if !checked.status.success() {
            let said = String::from_utf8_lossy(&checked.stderr);
            return Err(input(format!(
                "{path}: host {host}'s bridge: {}",
                said.trim().trim_start_matches("vg-bridge: ")
            )));
        }
        out.push(ProcessCommand {
            name: format!("bridge-{host}"),
            exec: bridge.clone(),
            args,
            restart: Restart::Always,
            space: space.clone(),
            cpus: Vec::new(),
            priority: None,
        });
    }
    Ok(out)
}

/// A host bridge's (listen, connect) endpoints.
type Endpoints = (Vec<String>, Vec<String>);

/// Each host's (listen, connect) endpoints: the command line's for the host started,
/// else the launch file's; when no host names any, the first host listens on loopback
/// and the others connect to it (a free port when every host runs here, else
/// [`DEFAULT_PORT`]).
fn endpoints(launch: &Launch, start: &HostStart) -> anyhow::Result<BTreeMap<String, Endpoints>> {
    let hosts = launch.file.hosts();
    let mut out: BTreeMap<String, Endpoints> = hosts
        .iter()
        .map(|h| {
            let spec = launch.file.host.get(h).cloned().unwrap_or_default();
            (h.clone(), (spec.listen, spec.connect))
        })
        .collect();
    let given = !start.listen.is_empty() || !start.connect.is_empty();
    match &start.only {
        Some(h) if given => {
            out.insert(h.clone(), (start.listen.clone(), start.connect.clone()));
        }
        None if given => {
            for (i, h) in hosts.iter().enumerate() {
                let e = out.entry(h.clone()).or_default();
                if i == 0 && !start.listen.is_empty() {
                    e.0 = start.listen.clone();
                }
                if i > 0 && !start.connect.is_empty() {
                    e.1 = start.connect.clone();
                }
            }
        }
        _ => {}
    }
    if out.values().all(|(l, c)| l.is_empty() && c.is_empty()) {
        let port = if start.only.is_none() {
            free_port()?
        } else {
            DEFAULT_PORT
        };
        let endpoint = format!("tcp/127.0.0.1:{port}");
        for (i, h) in hosts.iter().enumerate() {
            let e = out.entry(h.clone()).or_default();
            if i == 0 {
                e.0 = vec![endpoint.clone()];
            } else {
                e.1 = vec![endpoint.clone()];
            }
        }
    }
    Ok(out)
}

/// A loopback TCP port free now.
fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")
        .map_err(|e| anyhow::anyhow!("finding a free loopback port for the bridges: {e}"))?;
    Ok(l.local_addr()?.port())
}
