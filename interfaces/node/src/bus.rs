//! Typed iceoryx2 ports for the topics of [`vg_interfaces::topics`].
//!
//! Each topic is a publish-subscribe service paired with an event service of the same
//! name: a [`Publisher`] notifies after every send, and a [`Subscriber`] can be attached
//! to a WaitSet (it is the listener's file descriptor that wakes it), so a process waits
//! on all its inputs at once without polling. Large payloads are written in place in
//! shared memory ([`Publisher::send_frame`]).
//!
//! Ports of `ipc::Service` are not `Send`: a port lives on the thread that made it.

use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;

use vg_interfaces::messages::{
    AnyBits, CameraFrame, FrameSlots, Message, SimControlRequest, SimControlResponse,
};
use vg_interfaces::topics::{self, MAX_NODES, MAX_PUBLISHERS, MAX_SUBSCRIBERS, Topic};
use vg_interfaces::{HEADER_VERSION, Header, MessageError};

/// The iceoryx2 service flavour every viewgraph process uses.
pub type Ipc = ipc::Service;

/// A received sample of `T`, still in shared memory.
pub type Received<T> = Sample<Ipc, T, ()>;

/// What went wrong on the bus. Each variant names the service it is about.
#[derive(Debug, Clone, thiserror::Error)]
pub enum BusError {
    /// The node (this process's handle on iceoryx2) could not be created.
    #[error("cannot create iceoryx2 node `{name}`: {source}")]
    Node {
        /// Node name.
        name: String,
        /// iceoryx2's error.
        #[source]
        source: Cause,
    },
    /// The prefix and topic do not make a valid service name.
    #[error("invalid service name `{0}`")]
    InvalidName(String),
    /// The service could not be opened or created (for instance: another deployment
    /// created it with a different payload type or size).
    #[error("cannot open service `{service}`: {source}")]
    Service {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: Cause,
    },
    /// A port (publisher, subscriber, notifier, listener, client, server) could not be
    /// created.
    #[error("cannot create a port on `{service}`: {source}")]
    Port {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: Cause,
    },
    /// Sending failed.
    #[error("cannot send on `{service}`: {source}")]
    Send {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: Cause,
    },
    /// Receiving failed.
    #[error("cannot receive on `{service}`: {source}")]
    Receive {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: Cause,
    },
    /// A message could not be built.
    #[error("on `{service}`: {source}")]
    Message {
        /// Service name.
        service: String,
        /// What was wrong with it.
        source: MessageError,
    },
    /// A port could not be attached to a WaitSet.
    #[error("cannot attach `{service}` to the WaitSet: {source}")]
    Attach {
        /// Service name.
        service: String,
        /// iceoryx2's error.
        #[source]
        source: Cause,
    },
    /// No answer within the time allowed.
    #[error("no answer on `{service}` within {timeout_ms} ms")]
    Timeout {
        /// Service name.
        service: String,
        /// The time allowed, ms.
        timeout_ms: u64,
    },
}

/// iceoryx2's error behind a [`BusError`], kept as its source.
pub type Cause = std::sync::Arc<dyn std::error::Error + Send + Sync>;

fn cause(e: impl std::error::Error + Send + Sync + 'static) -> Cause {
    std::sync::Arc::new(e)
}

/// The environment variable naming the bus space a process joins: a host of a
/// deployment across hosts run on one machine (`vg run --launch launch/two-hosts.toml`,
/// the two-host tests) gets a space of its own, so that nothing can pass between its
/// processes and another host's through shared memory. Unset: the machine's own bus,
/// the one `iox2 service list` shows.
pub const SPACE_ENV: &str = "VG_BUS_SPACE";

/// The longest bus-space name.
pub const MAX_SPACE: usize = 16;

/// The bus space [`SPACE_ENV`] names, if set and not empty.
pub fn space_from_env() -> Option<String> {
    std::env::var(SPACE_ENV).ok().filter(|s| !s.is_empty())
}

/// Whether `space` is a valid bus-space name: letters, digits, `-` and `_`, at most
/// [`MAX_SPACE`] (it becomes a folder and a file-name prefix, and iceoryx2's event
/// sockets live under it: a socket's path has room for 107 bytes).
pub fn valid_space(space: &str) -> bool {
    !space.is_empty()
        && space.len() <= MAX_SPACE
        && space
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

/// A service whose creation has hung for this many creation timeouts is a dead
/// creator's: iceoryx2 itself gives up opening one after its `creation_timeout` (1 s),
/// and a creation takes microseconds; three times that outlasts a creator stopped for
/// 2 s by `vg chaos`.
const STALE_CREATION_TIMEOUTS: u32 = 3;

/// Removes the static records of services whose creation never finished: a process
/// killed between creating a service's record and finalising it leaves the record
/// "hanging in creation", and iceoryx2 neither cleans it with the dead node (it reads
/// as no service) nor lets anyone open or create the service again — every process of
/// the deployment then fails to join its topic until the record goes. A record is
/// taken for hung when it still has the permissions iceoryx2 creates it with (owner
/// read and write; a finished one is read-only) and was last written more than
/// three creation timeouts ago (3 s by default). Returns how many were removed;
/// a directory that cannot be read removes none.
pub fn remove_stale_creations(config: &iceoryx2::config::Config) -> usize {
    use std::os::unix::fs::PermissionsExt;
    let (dir, prefix, suffix) = service_records(config);
    let stale = config.global.creation_timeout * STALE_CREATION_TIMEOUTS;
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name();
        let Some(name) = name.to_str() else {
            continue;
        };
        if !(name.starts_with(&prefix) && name.ends_with(&suffix)) {
            continue;
        }
        let Ok(meta) = entry.metadata() else {
            continue;
        };
        let hung = meta.is_file()
            && meta.permissions().mode() & 0o777 == 0o600
            && meta
                .modified()
                .ok()
                .and_then(|t| t.elapsed().ok())
                .is_some_and(|age| age > stale);
        if hung && std::fs::remove_file(entry.path()).is_ok() {
            tracing::warn!(
                "removed {name}, a service record left half-created by a process that died"
            );
            removed += 1;
        }
    }
    removed
}

/// Where `config` keeps its services' static records, and how their file names begin
/// and end: `{dir}/{prefix}{service hash}{suffix}`.
fn service_records(config: &iceoryx2::config::Config) -> (std::path::PathBuf, String, String) {
    let global = &config.global;
    (
        global.service_dir().to_string().into(),
        global.prefix.to_string(),
        global.service.static_config_storage_suffix.to_string(),
    )
}

/// The iceoryx2 configuration of bus space `space`: the global one, or for a space its
/// own root folder (`{root}/space-{space}/`) and its own prefix for the shared-memory
/// files (`iox2_{space}_`), so that two spaces share no file and no segment. Made once
/// per space a process uses.
pub fn space_config(space: Option<&str>) -> Result<&'static iceoryx2::config::Config, Cause> {
    use std::collections::BTreeMap;
    use std::sync::{Mutex, PoisonError};
    static SPACES: Mutex<BTreeMap<String, &'static iceoryx2::config::Config>> =
        Mutex::new(BTreeMap::new());
    let global = iceoryx2::config::Config::global_config();
    let Some(space) = space else {
        return Ok(global);
    };
    let invalid = |what: &str| -> Cause {
        std::sync::Arc::new(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("bus space {space:?} ({SPACE_ENV}): {what}"),
        ))
    };
    if !valid_space(space) {
        return Err(invalid(&format!(
            "use letters, digits, - and _ (at most {MAX_SPACE})"
        )));
    }
    let mut spaces = SPACES.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some(c) = spaces.get(space) {
        return Ok(c);
    }
    let mut config = global.clone();
    let mut root = global.global.root_path().to_string();
    if !root.ends_with('/') {
        root.push('/');
    }
    root.push_str(&format!("space-{space}/"));
    let root = Path::new(root.as_bytes()).map_err(|_| invalid("not a valid folder name"))?;
    config.global.set_root_path(&root);
    config.global.prefix = FileName::new(format!("iox2_{space}_").as_bytes())
        .map_err(|_| invalid("not a valid file-name prefix"))?;
    let config: &'static iceoryx2::config::Config = Box::leak(Box::new(config));
    spaces.insert(space.to_owned(), config);
    Ok(config)
}

/// One process's attachment to a deployment: an iceoryx2 node and the service prefix.
#[derive(Debug)]
pub struct Bus {
    node: Node<Ipc>,
    prefix: String,
}

impl Bus {
    /// Joins the deployment `prefix` as node `node_name`, first removing what dead
    /// processes left behind; in the bus space [`SPACE_ENV`] names, if it names one.
    pub fn open(prefix: &str, node_name: &str) -> Result<Bus, BusError> {
        Bus::open_in(prefix, node_name, space_from_env().as_deref())
    }

    /// As [`Bus::open`], in bus space `space` (`None`: the machine's own).
    pub fn open_in(prefix: &str, node_name: &str, space: Option<&str>) -> Result<Bus, BusError> {
        let node_err = |source: Cause| BusError::Node {
            name: node_name.to_owned(),
            source,
        };
        // iceoryx2 warns on stderr when it runs without a config file, which is how we
        // run it; its errors still show (IOX2_LOG_LEVEL overrides).
        set_log_level_from_env_or(LogLevel::Error);
        crate::stop::install();
        let name = NodeName::new(node_name).map_err(|e| node_err(cause(e)))?;
        let config = space_config(space).map_err(node_err)?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(config)
            .create::<Ipc>()
            .map_err(|e| node_err(cause(e)))?;
        node.try_cleanup_dead_nodes();
        remove_stale_creations(config);
        Ok(Bus {
            node,
            prefix: prefix.to_owned(),
        })
    }

    /// The deployment's service prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The underlying iceoryx2 node.
    pub fn node(&self) -> &Node<Ipc> {
        &self.node
    }

    /// Removes the resources of processes that died without cleaning up; returns how many
    /// dead nodes were cleaned.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        let cleaned = self.node.try_cleanup_dead_nodes().cleanups;
        remove_stale_creations(self.node.config());
        cleaned
    }

    fn name(&self, topic: &str) -> Result<(String, ServiceName), BusError> {
        let full = topics::service_name(&self.prefix, topic);
        let sn = ServiceName::new(&full).map_err(|_| BusError::InvalidName(full.clone()))?;
        Ok((full, sn))
    }

    fn event(&self, full: &str, sn: &ServiceName) -> Result<PortFactoryEvent, BusError> {
        self.node
            .service_builder(sn)
            .event()
            .max_notifiers(MAX_PUBLISHERS + MAX_SUBSCRIBERS)
            .max_listeners(MAX_SUBSCRIBERS + MAX_PUBLISHERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: full.to_owned(),
                source: cause(e),
            })
    }

    fn pubsub<T: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<(String, PortFactoryPubSub<T>, PortFactoryEvent), BusError> {
        let (full, sn) = self.name(topic.name)?;
        let service = self
            .node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .subscriber_max_buffer_size(topic.buffer)
            .history_size(topic.history)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_publishers(MAX_PUBLISHERS)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: full.clone(),
                source: cause(e),
            })?;
        let event = self.event(&full, &sn)?;
        Ok((full, service, event))
    }

    /// The publishers and subscribers of `topic` now, or `None` if the topic's service
    /// does not exist (it is opened, never created, to look).
    pub fn topic_ports<T: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Option<(usize, usize)>, BusError> {
        let (full, sn) = self.name(topic.name)?;
        let opened = self
            .node
            .service_builder(&sn)
            .publish_subscribe::<T>()
            .open();
        match opened {
            Ok(service) => {
                let d = service.dynamic_config();
                Ok(Some((d.number_of_publishers(), d.number_of_subscribers())))
            }
            Err(iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError::DoesNotExist) => {
                Ok(None)
            }
            Err(e) => Err(BusError::Service {
                service: full,
                source: cause(e),
            }),
        }
    }

    /// A publisher of `topic`.
    pub fn publisher<T: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Publisher<T>, BusError> {
        let (full, service, event) = self.pubsub(topic)?;
        let port = |e: Cause| BusError::Port {
            service: full.clone(),
            source: e,
        };
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| port(cause(e)))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|e| port(cause(e)))?;
        Ok(Publisher {
            service: full,
            publisher,
            notifier,
            frame_slots: std::sync::Mutex::new(FrameSlots::new()),
        })
    }

    /// A subscriber of `topic`.
    pub fn subscriber<T: std::fmt::Debug + ZeroCopySend + 'static>(
        &self,
        topic: &Topic<T>,
    ) -> Result<Subscriber<T>, BusError> {
        let (full, service, event) = self.pubsub(topic)?;
        let port = |e: Cause| BusError::Port {
            service: full.clone(),
            source: e,
        };
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| port(cause(e)))?;
        let listener = event
            .listener_builder()
            .create()
            .map_err(|e| port(cause(e)))?;
        Ok(Subscriber {
            service: full,
            subscriber,
            listener,
            guard: Guard::new(),
        })
    }

    fn control(
        &self,
    ) -> Result<
        (
            String,
            PortFactoryControl,
            PortFactoryEvent,
            PortFactoryEvent,
        ),
        BusError,
    > {
        let (full, sn) = self.name(topics::SIM_CONTROL)?;
        let service = self
            .node
            .service_builder(&sn)
            .request_response::<SimControlRequest, SimControlResponse>()
            .max_clients(MAX_SUBSCRIBERS)
            .max_servers(2)
            .max_nodes(MAX_NODES)
            .open_or_create()
            .map_err(|e| BusError::Service {
                service: full.clone(),
                source: cause(e),
            })?;
        let requests = self.event(&full, &sn)?;
        let (rfull, rsn) = self.name(&format!("{}/response", topics::SIM_CONTROL))?;
        let responses = self.event(&rfull, &rsn)?;
        Ok((full, service, requests, responses))
    }

    /// The simulator's end of `sim/control`.
    pub fn control_server(&self) -> Result<ControlServer, BusError> {
        let (full, service, requests, responses) = self.control()?;
        let port = |e: Cause| BusError::Port {
            service: full.clone(),
            source: e,
        };
        Ok(ControlServer {
            server: service
                .server_builder()
                .create()
                .map_err(|e| port(cause(e)))?,
            listener: requests
                .listener_builder()
                .create()
                .map_err(|e| port(cause(e)))?,
            notifier: responses
                .notifier_builder()
                .create()
                .map_err(|e| port(cause(e)))?,
            service: full,
            malformed: std::cell::Cell::new(0),
        })
    }

    /// A tool's end of `sim/control`.
    pub fn control_client(&self) -> Result<ControlClient, BusError> {
        let (full, service, requests, responses) = self.control()?;
        let port = |e: Cause| BusError::Port {
            service: full.clone(),
            source: e,
        };
        Ok(ControlClient {
            client: service
                .client_builder()
                .create()
                .map_err(|e| port(cause(e)))?,
            notifier: requests
                .notifier_builder()
                .create()
                .map_err(|e| port(cause(e)))?,
            listener: responses
                .listener_builder()
                .create()
                .map_err(|e| port(cause(e)))?,
            service: full,
        })
    }

    /// A WaitSet for this process's event loop.
    pub fn waitset(&self) -> Result<WaitSet<Ipc>, BusError> {
        WaitSetBuilder::new()
            .create::<Ipc>()
            .map_err(|e| BusError::Port {
                service: "waitset".into(),
                source: cause(e),
            })
    }
}

/// Whether a WaitSet run ended because the process was asked to stop (Ctrl-C, SIGTERM).
pub fn stopping(result: iceoryx2::waitset::WaitSetRunResult) -> bool {
    use iceoryx2::waitset::WaitSetRunResult;
    match result {
        WaitSetRunResult::TerminationRequest => true,
        // Any signal cuts a wait short — SIGCONT after a SIGSTOP does even without a
        // handler (epoll is never restarted after a stop) — and only SIGINT or SIGTERM,
        // which `crate::stop` keeps, asks to stop.
        WaitSetRunResult::Interrupt => crate::stop::requested().is_some(),
        _ => false,
    }
}

/// Sleeps up to `timeout` on `node`; whether the process was asked to stop (SIGINT,
/// SIGTERM) — not merely woken by another signal, as SIGCONT after a SIGSTOP wakes it.
pub fn sleep_or_stop(node: &Node<Ipc>, timeout: Duration) -> bool {
    use iceoryx2::node::NodeWaitFailure;
    if crate::stop::requested().is_some() {
        return true;
    }
    match node.wait(timeout) {
        Ok(()) => crate::stop::requested().is_some(),
        Err(NodeWaitFailure::TerminationRequest) => true,
        Err(NodeWaitFailure::Interrupt) => crate::stop::requested().is_some(),
    }
}

/// Waits until something attached to `waitset` is ready (the caller then receives);
/// `Ok(false)` when the process was asked to stop (Ctrl-C, SIGTERM).
pub fn wait(waitset: &WaitSet<Ipc>) -> Result<bool, BusError> {
    if crate::stop::requested().is_some() {
        return Ok(false);
    }
    let result = waitset
        .wait_and_process_once(|_| CallbackProgression::Continue)
        .map_err(|e| BusError::Receive {
            service: "waitset".into(),
            source: cause(e),
        })?;
    Ok(!stopping(result))
}

/// The names of every iceoryx2 service of deployment `prefix` (`{prefix}/…`), each
/// once (a topic's publish-subscribe and event services share a name), sorted; in the
/// bus space [`SPACE_ENV`] names, if any.
pub fn services(prefix: &str) -> Result<Vec<String>, BusError> {
    services_in(prefix, space_from_env().as_deref())
}

/// As [`services`], in bus space `space` (`None`: the machine's own).
pub fn services_in(prefix: &str, space: Option<&str>) -> Result<Vec<String>, BusError> {
    set_log_level_from_env_or(LogLevel::Error);
    let mut names = std::collections::BTreeSet::new();
    let start = format!("{prefix}/");
    let config = space_config(space).map_err(|e| BusError::Receive {
        service: format!("{prefix}/*"),
        source: e,
    })?;
    Ipc::list(config, |details| {
        let name = details.static_details.name().to_string();
        if name.starts_with(&start) {
            names.insert(name);
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Receive {
        service: format!("{prefix}/*"),
        source: cause(e),
    })?;
    Ok(names.into_iter().collect())
}

/// The prefixes of every deployment whose services exist on this machine (a service
/// named `{prefix}/{topic}` for one of our topics), sorted; in the bus space
/// [`SPACE_ENV`] names, if any.
pub fn prefixes() -> Result<Vec<String>, BusError> {
    set_log_level_from_env_or(LogLevel::Error);
    let mut found = std::collections::BTreeSet::new();
    let config = space_config(space_from_env().as_deref()).map_err(|e| BusError::Receive {
        service: "*".into(),
        source: e,
    })?;
    Ipc::list(config, |details| {
        let name = details.static_details.name().to_string();
        let ours = vg_interfaces::topics::topic_names()
            .chain([vg_interfaces::topics::SIM_CONTROL])
            .find_map(|t| name.strip_suffix(t).and_then(|p| p.strip_suffix('/')));
        if let Some(p) = ours.filter(|p| !p.is_empty()) {
            found.insert(p.to_owned());
        }
        CallbackProgression::Continue
    })
    .map_err(|e| BusError::Receive {
        service: "*".into(),
        source: cause(e),
    })?;
    Ok(found.into_iter().collect())
}

/// One wait of `waitset`, for at most `timeout`.
fn wait_once(
    waitset: &WaitSet<Ipc>,
    timeout: Duration,
) -> Result<iceoryx2::waitset::WaitSetRunResult, BusError> {
    waitset
        .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, timeout)
        .map_err(|e| BusError::Receive {
            service: "waitset".into(),
            source: cause(e),
        })
}

/// As [`wait`], for at most `timeout`.
pub fn wait_timeout(waitset: &WaitSet<Ipc>, timeout: Duration) -> Result<bool, BusError> {
    if crate::stop::requested().is_some() {
        return Ok(false);
    }
    Ok(!stopping(wait_once(waitset, timeout)?))
}

/// As [`wait_timeout`], saying which request to stop ended the wait: `Ok(None)` when
/// samples may be ready or the time is up. The WaitSet reports a signal that cut its
/// wait short as an interrupt whichever it was; [`crate::stop`], which kept the request,
/// says which.
pub fn wait_timeout_or_stop(
    waitset: &WaitSet<Ipc>,
    timeout: Duration,
) -> Result<Option<crate::process::Interrupted>, BusError> {
    use iceoryx2::waitset::WaitSetRunResult;
    // A signal that came while the process was not waiting.
    if let Some(signal) = stop_signal() {
        return Ok(Some(signal));
    }
    Ok(match wait_once(waitset, timeout)? {
        // Woken by a signal, or told of one by iceoryx2 (whose handler runs after
        // ours, which has recorded it): SIGINT or SIGTERM asks to stop, any other
        // (SIGCONT after a SIGSTOP) does not.
        WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => stop_signal(),
        _ => None,
    })
}

/// The request to stop (SIGINT, SIGTERM) this process got, if any ([`crate::stop`]):
/// kept from the first, whatever signals came after it. Other signals are not one. The
/// first call installs the handler, so a process that waits on no WaitSet calls it once
/// before it starts anything.
pub fn stop_signal() -> Option<crate::process::Interrupted> {
    crate::stop::requested()
}

/// The WaitSet type of every process's event loop.
pub type Waiter = WaitSet<Ipc>;

type PortFactoryEvent = iceoryx2::service::port_factory::event::PortFactory<Ipc>;
type PortFactoryPubSub<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, T, ()>;
type PortFactoryControl = iceoryx2::service::port_factory::request_response::PortFactory<
    Ipc,
    SimControlRequest,
    (),
    SimControlResponse,
    (),
>;

/// Publishes `T` on one topic and wakes its subscribers.
#[derive(Debug)]
pub struct Publisher<T: std::fmt::Debug + ZeroCopySend + 'static> {
    service: String,
    publisher: iceoryx2::port::publisher::Publisher<Ipc, T, ()>,
    notifier: Notifier<Ipc>,
    /// Camera frames: the shared-memory slots zeroed so far (unused for other payloads).
    frame_slots: std::sync::Mutex<FrameSlots>,
}

impl<T: std::fmt::Debug + ZeroCopySend + 'static> Publisher<T> {
    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Sends a small message (copied once into shared memory) and notifies.
    pub fn send(&self, value: T) -> Result<(), BusError> {
        self.publisher
            .send_copy(value)
            .map_err(|e| self.send_err(cause(e)))?;
        self.notify()
    }

    fn notify(&self) -> Result<(), BusError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| self.send_err(cause(e)))
    }

    fn send_err(&self, source: Cause) -> BusError {
        BusError::Send {
            service: self.service.clone(),
            source,
        }
    }
}

impl<T: AnyBits> Publisher<T> {
    /// Sends a sample whose bytes `fill` writes as it likes — garbage included (the
    /// hostile-sample injector's port): the slot is zeroed, handed to `fill` as bytes,
    /// sent and notified.
    pub fn send_bytes(&self, fill: impl FnOnce(&mut [u8])) -> Result<(), BusError> {
        self.send_filled(|bytes| {
            fill(bytes);
            Ok(())
        })
        .map(|_| ())
    }

    /// Sends a sample another host's bridge sent: its first bytes are `used` (at most
    /// one `T`; the rest of the slot is zero), `edit` then amends the header in place,
    /// and the sample goes out only if it passes [`Message::check`] — else it is
    /// dropped unsent and the reason returned (`Ok(Err(why))`). Written in place in
    /// shared memory, with no copy through the stack.
    pub fn send_used(
        &self,
        used: &[u8],
        edit: impl FnOnce(&mut Header),
    ) -> Result<Result<(), &'static str>, BusError> {
        if used.len() > std::mem::size_of::<T>() || used.len() < std::mem::size_of::<Header>() {
            return Ok(Err("a sample of the wrong size"));
        }
        self.send_filled(|bytes| {
            bytes[..used.len()].copy_from_slice(used);
            let value = T::view_mut(bytes).ok_or("a slot not aligned for its type")?;
            edit(value.header_mut());
            value.check()
        })
    }

    /// Loans a slot, zeroes it, lets `fill` write its bytes and sends it if `fill` says
    /// so; a slot `fill` refuses is dropped unsent and the reason returned.
    fn send_filled(
        &self,
        fill: impl FnOnce(&mut [u8]) -> Result<(), &'static str>,
    ) -> Result<Result<(), &'static str>, BusError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| self.send_err(cause(e)))?;
        let slot: &mut MaybeUninit<T> = sample.payload_mut();
        let p = slot.as_mut_ptr().cast::<u8>();
        let n = std::mem::size_of::<T>();
        // SAFETY: `p` points to the `n` writable bytes of one `T` in the loaned slot (we
        // hold the `&mut`); zeroing them all initialises them, so the slice covers
        // initialised bytes only.
        let bytes = unsafe {
            std::ptr::write_bytes(p, 0, n);
            std::slice::from_raw_parts_mut(p, n)
        };
        if let Err(why) = fill(bytes) {
            return Ok(Err(why));
        }
        // SAFETY: every byte was initialised above, and `T: AnyBits` makes whatever
        // `fill` left there a valid `T`.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| self.send_err(cause(e)))?;
        self.notify().map(Ok)
    }
}

impl Publisher<CameraFrame> {
    /// Loans a frame in shared memory, lets `fill` write its `width`×`height` pixels in
    /// place and return the frame's header, sends it and notifies.
    pub fn send_frame(
        &self,
        width: u32,
        height: u32,
        fill: impl FnOnce(&mut [u8]) -> Header,
    ) -> Result<(), BusError> {
        let mut sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| self.send_err(cause(e)))?;
        let slot: &mut MaybeUninit<CameraFrame> = sample.payload_mut();
        let mut slots = self
            .frame_slots
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        // SAFETY: the slot is one of this publisher's data segment, which stays mapped
        // at one address while the publisher (and so `frame_slots`) lives; only this
        // publisher writes it, through `frame_slots`, and subscribers map it read-only.
        unsafe { slots.init(slot, width, height, fill) }.map_err(|e| BusError::Message {
            service: self.service.clone(),
            source: e,
        })?;
        drop(slots);
        // SAFETY: `init` returned Ok, so every field of the frame is initialised.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| self.send_err(cause(e)))?;
        self.notify()
    }
}

/// Receives `T` from one topic; attach it to a WaitSet to wait for samples.
///
/// A sample in shared memory was written by another process and may be garbage, so
/// every one is checked before [`Subscriber::receive`] hands it out: its format version,
/// [`Message::check`] (lengths, enum values, floats, padding) and a sequence number
/// within [`SEQ_WINDOW`] of the last one taken. A bad sample is dropped, counted
/// ([`Subscriber::foreign`], [`Subscriber::malformed`]) and reported on stderr at most
/// once every [`WARN_EVERY`].
#[derive(Debug)]
pub struct Subscriber<T: std::fmt::Debug + ZeroCopySend + 'static> {
    service: String,
    subscriber: iceoryx2::port::subscriber::Subscriber<Ipc, T, ()>,
    listener: Listener<Ipc>,
    guard: Guard,
}

/// How far a sample's sequence number may lie from the last one a subscriber took
/// (2^24 frames: six days at 30 Hz, four hours at 1 kHz in lockstep). One further out
/// is dropped, unless the next sample lies within the window of it too: then the
/// sequence has really moved (a simulator restarted without its state, a replay from
/// another frame) and the subscriber follows it. Two garbage numbers that close fall
/// together with a chance of 2^-39.
pub const SEQ_WINDOW: u64 = 1 << 24;

/// The least time between two warnings of one subscriber about dropped samples.
pub const WARN_EVERY: Duration = Duration::from_secs(10);

/// Sentinel for "none yet" in [`Guard`]'s sequence numbers.
const NO_SEQ: u64 = u64::MAX;

/// What a subscriber remembers to judge the next sample: the last sequence number it
/// took, one out of the window it refused, its counts and when it last warned.
#[derive(Debug)]
struct Guard {
    last_seq: std::sync::atomic::AtomicU64,
    outlier: std::sync::atomic::AtomicU64,
    foreign: std::sync::atomic::AtomicU64,
    malformed: std::sync::atomic::AtomicU64,
    warned_at: std::sync::Mutex<Option<Instant>>,
}

/// Whether `a` and `b` are within [`SEQ_WINDOW`] of each other.
fn near(a: u64, b: u64) -> bool {
    a.abs_diff(b) <= SEQ_WINDOW
}

impl Guard {
    fn new() -> Guard {
        Guard {
            last_seq: std::sync::atomic::AtomicU64::new(NO_SEQ),
            outlier: std::sync::atomic::AtomicU64::new(NO_SEQ),
            foreign: std::sync::atomic::AtomicU64::new(0),
            malformed: std::sync::atomic::AtomicU64::new(0),
            warned_at: std::sync::Mutex::new(None),
        }
    }

    /// Judges one sample: true to hand it out; false when it was dropped (and counted).
    fn admit<T: Message>(&self, m: &T, service: &str) -> bool {
        use std::sync::atomic::Ordering::Relaxed;
        let h = m.header();
        if h.version != HEADER_VERSION {
            self.foreign.fetch_add(1, Relaxed);
            self.warn(service, "another format version");
            return false;
        }
        let verdict = m.check().and_then(|()| {
            let seq = h.seq;
            let last = self.last_seq.load(Relaxed);
            let outlier = self.outlier.load(Relaxed);
            if last == NO_SEQ || near(seq, last) || (outlier != NO_SEQ && near(seq, outlier)) {
                self.last_seq.store(seq, Relaxed);
                self.outlier.store(NO_SEQ, Relaxed);
                Ok(())
            } else {
                self.outlier.store(seq, Relaxed);
                Err("a sequence number far from the last one")
            }
        });
        match verdict {
            Ok(()) => true,
            Err(why) => {
                self.malformed.fetch_add(1, Relaxed);
                self.warn(service, why);
                false
            }
        }
    }

    /// Says on stderr that samples were dropped, at most once every [`WARN_EVERY`].
    fn warn(&self, service: &str, why: &str) {
        let Ok(mut at) = self.warned_at.lock() else {
            return;
        };
        if at.is_some_and(|t| t.elapsed() < WARN_EVERY) {
            return;
        }
        *at = Some(Instant::now());
        use std::sync::atomic::Ordering::Relaxed;
        let n = self.foreign.load(Relaxed) + self.malformed.load(Relaxed);
        tracing::warn!("{service}: dropped a malformed sample ({why}); {n} dropped so far");
    }
}

impl<T: Message> Subscriber<T> {
    /// The service name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Samples dropped so far because their header has another format version.
    pub fn foreign(&self) -> u64 {
        self.guard
            .foreign
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Samples of this version dropped so far as malformed: a failed
    /// [`Message::check`], or a sequence number out of [`SEQ_WINDOW`].
    pub fn malformed(&self) -> u64 {
        self.guard
            .malformed
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Every sample dropped so far: [`Subscriber::foreign`] and
    /// [`Subscriber::malformed`].
    pub fn refused(&self) -> u64 {
        self.foreign() + self.malformed()
    }

    /// Takes the next sample that passes the checks, if one is waiting. When none is,
    /// pending wake-ups are consumed (so a WaitSet does not wake again for samples
    /// already taken) and the queue is looked at once more: a sample sent after that
    /// look notifies anew, so none is missed, and the hot path — a sample waiting —
    /// costs no system call.
    pub fn receive(&self) -> Result<Option<Received<T>>, BusError> {
        if let Some(s) = self.take()? {
            return Ok(Some(s));
        }
        self.listener
            .try_wait(|_| {})
            .map_err(|e| self.receive_err(cause(e)))?;
        self.take()
    }

    /// The next sample already delivered (malformed ones dropped and counted, as by
    /// [`Subscriber::receive`]), without a system call: the input's wake-ups are left
    /// for a later `receive` to drain, so a WaitSet still wakes for them. A stage takes
    /// its frame this way and sends its answer before it drains (the graph process:
    /// an empty `receive` costs a `recvfrom` on the event's socket, one an input).
    pub fn take(&self) -> Result<Option<Received<T>>, BusError> {
        while let Some(s) = self
            .subscriber
            .receive()
            .map_err(|e| self.receive_err(cause(e)))?
        {
            if self.guard.admit(s.payload(), &self.service) {
                return Ok(Some(s));
            }
        }
        Ok(None)
    }

    /// Whether a sample is waiting, without taking it or any wake-up (what a spinning
    /// process polls, [`crate::spin::ArrivalSpin`]). An error counts as ready: the
    /// receive that follows reports it.
    pub fn has_samples(&self) -> bool {
        self.subscriber.has_samples().unwrap_or(true)
    }

    /// Waits up to `timeout` for the next sample (for tools and tests; processes use a
    /// WaitSet).
    pub fn receive_timeout(&self, timeout: Duration) -> Result<Option<Received<T>>, BusError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(s) = self.receive()? {
                return Ok(Some(s));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            self.listener
                .timed_wait(|_| {}, left.min(Duration::from_millis(50)))
                .map_err(|e| self.receive_err(cause(e)))?;
        }
    }

    fn receive_err(&self, source: Cause) -> BusError {
        BusError::Receive {
            service: self.service.clone(),
            source,
        }
    }
}

impl<T: std::fmt::Debug + ZeroCopySend + 'static> FileDescriptorBased for Subscriber<T> {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl<T: std::fmt::Debug + ZeroCopySend + 'static> SynchronousMultiplexing for Subscriber<T> {}

/// The simulator's end of `sim/control`; attach it to a WaitSet.
#[derive(Debug)]
pub struct ControlServer {
    service: String,
    server: iceoryx2::port::server::Server<Ipc, SimControlRequest, (), SimControlResponse, ()>,
    listener: Listener<Ipc>,
    notifier: Notifier<Ipc>,
    malformed: std::cell::Cell<u64>,
}

impl ControlServer {
    /// Requests refused so far as malformed ([`SimControlRequest::check`]): each was
    /// answered "not carried out" without reaching the simulator.
    pub fn malformed(&self) -> u64 {
        self.malformed.get()
    }

    /// Answers every waiting request with `answer` (a malformed one with "not carried
    /// out", counted); returns how many were passed to `answer`.
    pub fn serve(
        &self,
        mut answer: impl FnMut(&SimControlRequest) -> SimControlResponse,
    ) -> Result<usize, BusError> {
        self.serve_or_drop(|r| Some(answer(r)))
    }

    /// As [`ControlServer::serve`], but a request `answer` has no answer for (`None`:
    /// the simulator behind a bridge did not answer in time) is dropped unanswered, so
    /// that its client times out and asks again rather than hear "not carried out".
    pub fn serve_or_drop(
        &self,
        mut answer: impl FnMut(&SimControlRequest) -> Option<SimControlResponse>,
    ) -> Result<usize, BusError> {
        let err = |r: Cause| BusError::Receive {
            service: self.service.clone(),
            source: r,
        };
        self.listener.try_wait(|_| {}).map_err(|e| err(cause(e)))?;
        let mut n = 0;
        while let Some(req) = self.server.receive().map_err(|e| err(cause(e)))? {
            let resp = match req.payload().check() {
                Ok(()) => {
                    n += 1;
                    match answer(req.payload()) {
                        Some(r) => r,
                        None => continue,
                    }
                }
                Err(why) => {
                    let count = self.malformed.get() + 1;
                    self.malformed.set(count);
                    if count == 1 || count.is_power_of_two() {
                        tracing::warn!(
                            "{}: refused a malformed request ({why}); {count} so far",
                            self.service
                        );
                    }
                    SimControlResponse::refused()
                }
            };
            req.send_copy(resp).map_err(|e| BusError::Send {
                service: self.service.clone(),
                source: cause(e),
            })?;
        }
        if n > 0 {
            self.notifier.notify().map_err(|e| BusError::Send {
                service: self.service.clone(),
                source: cause(e),
            })?;
        }
        Ok(n)
    }
}

impl FileDescriptorBased for ControlServer {
    fn file_descriptor(&self) -> &FileDescriptor {
        self.listener.file_descriptor()
    }
}

impl SynchronousMultiplexing for ControlServer {}

/// A port a process waits on: a subscriber or the control server.
pub trait Waitable: SynchronousMultiplexing + std::fmt::Debug {
    /// The service name.
    fn service(&self) -> &str;
}

impl<T: std::fmt::Debug + ZeroCopySend + 'static> Waitable for Subscriber<T> {
    fn service(&self) -> &str {
        &self.service
    }
}

impl Waitable for ControlServer {
    fn service(&self) -> &str {
        &self.service
    }
}

/// Attaches a timer to `waitset` that wakes the loop every `period` (deadmen, pacing).
pub fn attach_interval<'a>(
    waitset: &'a Waiter,
    period: Duration,
) -> Result<iceoryx2::waitset::WaitSetGuard<'a, 'static, Ipc>, BusError> {
    waitset
        .attach_interval(period)
        .map_err(|e| BusError::Attach {
            service: format!("a {} ms timer", period.as_millis()),
            source: cause(e),
        })
}

/// Attaches `port` to `waitset`, so that a sample (or request) on it wakes the loop; the
/// guard detaches it when dropped.
pub fn attach<'a>(
    waitset: &'a Waiter,
    port: &'a impl Waitable,
) -> Result<iceoryx2::waitset::WaitSetGuard<'a, 'a, Ipc>, BusError> {
    waitset
        .attach_notification(port)
        .map_err(|e| BusError::Attach {
            service: port.service().to_owned(),
            source: cause(e),
        })
}

/// A tool's end of `sim/control`.
#[derive(Debug)]
pub struct ControlClient {
    service: String,
    client: iceoryx2::port::client::Client<Ipc, SimControlRequest, (), SimControlResponse, ()>,
    notifier: Notifier<Ipc>,
    listener: Listener<Ipc>,
}

impl ControlClient {
    /// Sends `request` and waits up to `timeout` for the answer.
    pub fn request(
        &self,
        request: SimControlRequest,
        timeout: Duration,
    ) -> Result<SimControlResponse, BusError> {
        let send = |r: Cause| BusError::Send {
            service: self.service.clone(),
            source: r,
        };
        let pending = self.client.send_copy(request).map_err(|e| send(cause(e)))?;
        self.notifier.notify().map_err(|e| send(cause(e)))?;
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(resp) = pending.receive().map_err(|e| BusError::Receive {
                service: self.service.clone(),
                source: cause(e),
            })? {
                return Ok(*resp.payload());
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(BusError::Timeout {
                    service: self.service.clone(),
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            // Another client's answer may wake us too; then we simply look again.
            let _ = self
                .listener
                .timed_wait(|_| {}, left.min(Duration::from_millis(20)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::waitset::WaitSetRunResult;
    use vg_interfaces::messages::{MotionCommand, SimPose};

    fn prefix(test: &str) -> String {
        format!("vgt-unit-{}-{test}", std::process::id())
    }

    #[test]
    fn a_service_record_left_hanging_in_creation_is_removed_once_stale() {
        use std::os::unix::fs::PermissionsExt;
        let space = format!("vgt{}-stale", std::process::id());
        let config = space_config(Some(&space)).expect("space");
        let (dir, prefix, suffix) = service_records(config);
        std::fs::create_dir_all(&dir).expect("service dir");
        let old = std::time::SystemTime::now() - Duration::from_secs(60);
        let record = |name: &str, mode: u32, modified: std::time::SystemTime| {
            let path = dir.join(format!("{prefix}{name}{suffix}"));
            let f = std::fs::File::create(&path).expect("record");
            f.set_modified(modified).expect("mtime");
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).expect("mode");
            path
        };
        // Hung for a minute; finished (read-only) a minute ago; being created now.
        let hung = record("hung", 0o600, old);
        let finished = record("finished", 0o400, old);
        let creating = record("creating", 0o600, std::time::SystemTime::now());
        assert_eq!(remove_stale_creations(config), 1);
        assert!(!hung.exists());
        assert!(finished.exists() && creating.exists());
        for path in [finished, creating] {
            std::fs::remove_file(path).expect("clean up");
        }
    }

    #[test]
    fn one_waitset_wakes_on_either_topic_without_polling() {
        let bus = Bus::open(&prefix("waitset"), "unit").expect("bus");
        let motion_pub = bus.publisher(&topics::ROBOT_MOTION).expect("publisher");
        let pose_pub = bus.publisher(&topics::SIM_POSE).expect("publisher");
        let motion = bus.subscriber(&topics::ROBOT_MOTION).expect("subscriber");
        let pose = bus.subscriber(&topics::SIM_POSE).expect("subscriber");
        let ws = bus.waitset().expect("waitset");
        let g_motion = ws.attach_notification(&motion).expect("attach");
        let g_pose = ws.attach_notification(&pose).expect("attach");

        pose_pub
            .send(SimPose {
                header: Header::new(3, 0),
                x_m: 0.25,
                y_m: 0.5,
                heading_rad: 0.0,
                sim_time_s: 0.1,
                collided: 0,
                reserved: [0; 7],
            })
            .expect("send");
        let mut woke = (false, false);
        let r = ws
            .wait_and_process_once_with_timeout(
                |id| {
                    woke.0 |= id.has_event_from(&g_motion);
                    woke.1 |= id.has_event_from(&g_pose);
                    CallbackProgression::Continue
                },
                Duration::from_secs(10),
            )
            .expect("wait");
        assert_eq!(r, WaitSetRunResult::AllEventsHandled);
        assert_eq!(woke, (false, true), "only the pose topic woke it");
        let p = pose.receive().expect("receive").expect("a pose");
        assert_eq!((p.header.seq, p.x_m), (3, 0.25));
        assert!(motion.receive().expect("receive").is_none());

        motion_pub
            .send(MotionCommand::new(Header::new(4, 0), 0.1, -0.1))
            .expect("send");
        let got = motion
            .receive_timeout(Duration::from_secs(10))
            .expect("receive")
            .expect("a command");
        assert_eq!((got.header.seq, got.left_mps), (4, 0.1));
    }

    /// `take` gives the sample and leaves its wake-up: a WaitSet wakes for it again, and
    /// only the empty `receive` after it drains it, so that the next wait blocks.
    #[test]
    fn take_leaves_the_wake_up_for_receive_to_drain() {
        let bus = Bus::open(&prefix("take"), "unit").expect("bus");
        let motion_pub = bus.publisher(&topics::ROBOT_MOTION).expect("publisher");
        let motion = bus.subscriber(&topics::ROBOT_MOTION).expect("subscriber");
        let ws = bus.waitset().expect("waitset");
        let guard = ws.attach_notification(&motion).expect("attach");
        // Whether the WaitSet wakes for `motion` within `timeout`.
        let wakes = |timeout: Duration| {
            let mut woke = false;
            ws.wait_and_process_once_with_timeout(
                |id| {
                    woke |= id.has_event_from(&guard);
                    CallbackProgression::Continue
                },
                timeout,
            )
            .expect("wait");
            woke
        };
        motion_pub
            .send(MotionCommand::new(Header::new(7, 0), 0.1, 0.1))
            .expect("send");
        assert!(wakes(Duration::from_secs(10)), "the sample wakes it");
        let got = motion.take().expect("take").expect("the sample");
        assert_eq!(got.header.seq, 7);
        drop(got);
        assert!(motion.take().expect("take").is_none());
        assert!(wakes(Duration::from_secs(10)), "take left the wake-up");
        assert!(motion.receive().expect("receive").is_none());
        // Drained: the wait times out (a margin no loaded machine misses: nothing is
        // sent, so only a left-over wake-up could end it early).
        assert!(!wakes(Duration::from_millis(100)), "receive drained it");
    }

    /// The spinning wait loses nothing: samples every 5 ms, then one after a pause (late:
    /// the plain wait takes it), each received once and in order, with at most one
    /// window per sample. (What spinning buys in latency is measured by `vg trace`.)
    /// Thirty samples sent on a topic of deployment `name` by a thread of their own,
    /// sample k `gap_ms(k)` ms after the one before and just after `probe()` was read,
    /// taken through `spin`'s waits as a stage takes them: the sequence numbers
    /// received, in order, and what each probe read.
    fn spin_through<T: Send + 'static>(
        name: &str,
        spin: &mut crate::spin::ArrivalSpin,
        gap_ms: fn(u64) -> u64,
        probe: fn() -> T,
    ) -> (Vec<u64>, Vec<T>) {
        let bus = Bus::open(&prefix(name), "unit").expect("bus");
        let motion = bus.subscriber(&topics::ROBOT_MOTION).expect("subscriber");
        let ws = bus.waitset().expect("waitset");
        let _g = attach(&ws, &motion).expect("attach");
        // Ports stay on the thread that made them: the sender opens its own node.
        let sender_prefix = prefix(name);
        let sender = std::thread::spawn(move || {
            let bus = Bus::open(&sender_prefix, "unit-sender").expect("bus");
            let publisher = bus.publisher(&topics::ROBOT_MOTION).expect("publisher");
            let mut probed = Vec::new();
            for seq in 0..30u64 {
                std::thread::sleep(Duration::from_millis(gap_ms(seq)));
                probed.push(probe());
                publisher
                    .send(MotionCommand::new(Header::new(seq, 0), 0.0, 0.0))
                    .expect("send");
            }
            probed
        });
        let mut got = Vec::new();
        while got.len() < 30 {
            assert!(spin.wait(&ws, || motion.has_samples()).expect("wait"));
            while let Some(m) = motion.receive().expect("receive") {
                spin.arrived(Instant::now());
                got.push(m.header.seq);
            }
        }
        (got, sender.join().expect("sender"))
    }

    #[test]
    fn a_spinning_wait_takes_every_sample_with_one_window_each_at_most() {
        let mut spin = crate::spin::ArrivalSpin::new(1_000);
        let gap_ms = |seq| if seq == 25 { 60 } else { 5 };
        let (got, _) = spin_through("spin", &mut spin, gap_ms, || ());
        assert_eq!(got, (0..30).collect::<Vec<_>>());
        let (caught, missed) = spin.outcomes();
        // At most one window per sample, and the period is the senders' (≥ 5 ms; the
        // pause does not count).
        assert!(caught + missed <= 30, "{caught} + {missed}");
        assert!(
            spin.period()
                .is_some_and(|p| p >= Duration::from_millis(5) && p < Duration::from_millis(60)),
            "{:?}",
            spin.period()
        );
    }

    #[test]
    fn an_idle_window_keeps_the_idle_cpus_polling_while_the_stage_blocks() {
        use crate::spin::{ArrivalSpin, SpinArgs, SpinMode};
        // A window of ±2 ms around a sample due every 20 ms (at most an eighth of it).
        let mut spin = ArrivalSpin::from_args(SpinArgs {
            spin_us: 4_000,
            spin_mode: SpinMode::Idle,
        });
        // The sender reads the kernel's CPU latency just before each send: 0 while the
        // waiting stage holds its request, which it does only inside its window.
        let latency = || crate::idle::CpuLatency::current_us().ok();
        let (got, seen) = spin_through("idle", &mut spin, |_| 20, latency);
        assert_eq!(got, (0..30).collect::<Vec<_>>());
        if spin.mode() == SpinMode::Idle {
            // Once the period is learnt (from the 6th sample on), the request is held
            // when the sample comes: on a loaded machine a sender's sleep can overrun
            // the window, so a third of them is the bound, where no request gives none.
            let held = seen[6..].iter().filter(|v| **v == Some(0)).count();
            assert!(held * 3 >= seen.len() - 6, "{seen:?}");
            let (caught, _) = spin.outcomes();
            assert!(caught > 0 && spin.spun() > Duration::ZERO);
            // The request is lifted once the sample is in: held at most a window (and
            // epoll's millisecond of rounding, and one of slack) a sample, not all along.
            assert!(!spin.holding());
            assert!(
                spin.spun() < Duration::from_millis(6 * 30),
                "{:?}",
                spin.spun()
            );
        }
    }

    #[test]
    fn samples_of_another_format_version_are_dropped_and_counted() {
        let bus = Bus::open(&prefix("version"), "unit").expect("bus");
        let out = bus.publisher(&topics::ROBOT_MOTION).expect("publisher");
        let sub = bus.subscriber(&topics::ROBOT_MOTION).expect("subscriber");
        let mut old = Header::new(1, 0);
        old.version = HEADER_VERSION + 1;
        out.send(MotionCommand::new(old, 0.1, 0.1)).expect("send");
        out.send(MotionCommand::new(Header::new(2, 0), 0.2, 0.2))
            .expect("send");
        let got = sub
            .receive_timeout(Duration::from_secs(5))
            .expect("receive")
            .expect("the sample of this version");
        assert_eq!(got.header.seq, 2);
        assert_eq!(sub.foreign(), 1);
    }

    #[test]
    fn frames_travel_in_place_and_names_carry_the_prefix() {
        let bus = Bus::open(&prefix("frames"), "unit").expect("bus");
        let frames = bus.publisher(&topics::CAMERA_FRAME).expect("publisher");
        let sub = bus.subscriber(&topics::CAMERA_FRAME).expect("subscriber");
        assert_eq!(
            frames.service(),
            topics::service_name(&prefix("frames"), topics::CAMERA_FRAME.name)
        );
        frames
            .send_frame(4, 2, |px| {
                px.copy_from_slice(&[1, 2, 3, 4, 5, 6, 7, 8]);
                Header::new(9, 1)
            })
            .expect("send");
        let f = sub
            .receive_timeout(Duration::from_secs(10))
            .expect("receive")
            .expect("a frame");
        assert_eq!((f.width_px(), f.height_px(), f.header.seq), (4, 2, 9));
        assert_eq!(f.image().expect("fits"), &[1, 2, 3, 4, 5, 6, 7, 8]);
        let too_big = frames.send_frame(10_000, 10_000, |_| Header::new(0, 0));
        assert!(matches!(too_big, Err(BusError::Message { .. })));
    }
}
