//! `qolo health`, `qolo echo`, `qolo hz`: attach to a running instance as a monitor.
//!
//! A monitor is a node like any other, but it only subscribes, each of its subscribers leaves
//! `SLOTS_KEPT_FOR_CONTROL` slots free (so it can never keep a restarting control process
//! from its inputs), and it drains its buffers every 10 ms in its own process: the 400 Hz
//! loops only see one more queue to push a sample into.
//!
//! What it heard is judged by [`judge`], a pure function of the observations and `now`.

use qolo_mesh::{now_ns, CommonArgs, Mesh, Sub};
use qolo_msg::json::{self, Recorded};
use qolo_msg::*;
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::{Duration, Instant};

/// Options of `qolo health`.
#[derive(Debug, Clone, clap::Args)]
pub struct HealthArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Print one machine-readable snapshot (JSON) instead of the text report.
    #[arg(long, conflicts_with = "watch")]
    pub json: bool,
    /// Live terminal view, refreshed every --window-s (q, Esc or Ctrl-C quits).
    #[arg(long)]
    pub watch: bool,
    /// How long to listen before judging [s], 0.2 to 60.
    #[arg(long, default_value_t = 1.0, value_parser = window_s)]
    pub window_s: f64,
}

/// Options of `qolo echo`.
#[derive(Debug, Clone, clap::Args)]
pub struct EchoArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Topic: a service name such as qolo/safety/status (the leading / is optional).
    pub topic: String,
    /// Stop after this many samples (default: until Ctrl-C).
    #[arg(long)]
    pub count: Option<u64>,
}

/// Options of `qolo hz`.
#[derive(Debug, Clone, clap::Args)]
pub struct HzArgs {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Topic: a service name such as qolo/sensors/torso (the leading / is optional).
    pub topic: String,
    /// Report every this many seconds, 0.2 to 60.
    #[arg(long, default_value_t = 1.0, value_parser = window_s)]
    pub window_s: f64,
    /// Stop after this many reports (default: until Ctrl-C).
    #[arg(long)]
    pub count: Option<u64>,
}

fn window_s(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|_| format!("{s:?} is not a number of seconds"))?;
    if (0.2..=60.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{v} s is outside 0.2..=60 s"))
    }
}

/// How often a monitor drains its subscribers.
const POLL: Duration = Duration::from_millis(10);
/// A node whose newest heartbeat is older than this many heartbeat periods is dead.
const HEARTBEAT_PERIODS_DEAD: f64 = 3.0;
/// A topic's rate may differ from the expected one by this fraction.
const RATE_BAND: f64 = 0.10;

/// One sample as a monitor sees it: its header and its recorded form on demand.
trait Tap {
    fn service(&self) -> &'static str;
    /// Drains the subscriber, handing each sample's header (and, if `want_json`, its recorded
    /// form) to `f`.
    fn drain(&mut self, want_json: bool, f: &mut dyn FnMut(&Header, Option<Value>));
}

impl<T: Recorded> Tap for Sub<T> {
    fn service(&self) -> &'static str {
        T::SERVICE
    }
    fn drain(&mut self, want_json: bool, f: &mut dyn FnMut(&Header, Option<Value>)) {
        Sub::drain(self, |m| f(m.header(), want_json.then(|| json::encode(m))));
    }
}

/// The topics a monitor can tap, by service name.
fn tap(mesh: &Mesh, topic: &str) -> Result<Box<dyn Tap>, String> {
    let name = topic.trim_start_matches('/');
    fn open<T: Recorded>(mesh: &Mesh) -> Result<Box<dyn Tap>, String> {
        Ok(Box::new(
            mesh.monitor_subscriber::<T>(64)
                .map_err(|e| e.to_string())?,
        ))
    }
    struct Find<'a> {
        mesh: &'a Mesh,
        name: &'a str,
        found: Option<Result<Box<dyn Tap>, String>>,
    }
    impl RecordedVisitor for Find<'_> {
        type Error = std::convert::Infallible;
        fn visit<T: Recorded>(&mut self) -> Result<(), Self::Error> {
            if self.found.is_none() && self.name == T::SERVICE {
                self.found = Some(open::<T>(self.mesh));
            }
            Ok(())
        }
    }
    let mut find = Find {
        mesh,
        name,
        found: None,
    };
    let _ = visit_recorded(&mut find);
    find.found.unwrap_or_else(|| {
        let names: Vec<&str> = tapped_topics().into_iter().map(|(t, _)| t).collect();
        Err(format!(
            "unknown topic {topic:?}: one of {}",
            names.join(", ")
        ))
    })
}

/// Every topic a monitor taps (the contract's recorded list, `qolo_msg::visit_recorded`),
/// and whether it runs only with the sim.
fn tapped_topics() -> Vec<(&'static str, bool)> {
    struct List(Vec<(&'static str, bool)>);
    impl RecordedVisitor for List {
        type Error = std::convert::Infallible;
        fn visit<T: Recorded>(&mut self) -> Result<(), Self::Error> {
            self.0.push((T::SERVICE, qolo_msg::sim_only(T::SERVICE)));
            Ok(())
        }
    }
    let mut list = List(Vec::new());
    let _ = visit_recorded(&mut list);
    list.0
}

// ---- What was heard ----

/// Heartbeats of one node.
#[derive(Debug, Clone)]
pub struct NodeSeen {
    pub first: Heartbeat,
    pub last: Heartbeat,
    /// Epoch changes seen: the process restarted.
    pub restarts: u32,
}

/// Samples of one topic over the window.
#[derive(Debug, Clone, Default)]
pub struct TopicSeen {
    pub count: u64,
    pub first_stamp_ns: u64,
    pub last_stamp_ns: u64,
    /// Largest |interval - period| between consecutive samples [ns].
    pub max_jitter_ns: u64,
    /// Sum of the intervals' squared deviation from the period [ns^2] (for the RMS).
    pub sq_jitter_ns2: f64,
}

/// Everything a monitor heard in one window.
#[derive(Debug, Clone, Default)]
pub struct Observed {
    pub nodes: BTreeMap<String, NodeSeen>,
    pub topics: BTreeMap<&'static str, TopicSeen>,
    pub status: Option<SafetyStatus>,
    pub wheels: Option<WheelState>,
    /// iceoryx2's list of the instance's live nodes: (pid, name).
    pub live: Vec<(u32, String)>,
    /// iceoryx2 nodes that died without cleaning up.
    pub dead_nodes: usize,
    /// When the last drain of the window ended (CLOCK_MONOTONIC [ns]): what ages are judged at.
    pub end_ns: u64,
}

impl Observed {
    fn topic(&mut self, service: &'static str, h: &Header, period_ns: u64) {
        let t = self.topics.entry(service).or_default();
        if t.count > 0 {
            let dt = h.stamp_ns.saturating_sub(t.last_stamp_ns);
            let dev = dt.abs_diff(period_ns);
            t.max_jitter_ns = t.max_jitter_ns.max(dev);
            t.sq_jitter_ns2 += (dev as f64).powi(2);
        } else {
            t.first_stamp_ns = h.stamp_ns;
        }
        t.last_stamp_ns = h.stamp_ns;
        t.count += 1;
    }

    fn heartbeat(&mut self, hb: Heartbeat) {
        let name = hb.node_name().to_string();
        match self.nodes.get_mut(&name) {
            Some(n) => {
                if n.last.header.epoch != hb.header.epoch {
                    n.restarts += 1;
                    n.first = hb;
                }
                n.last = hb;
            }
            None => {
                self.nodes.insert(
                    name,
                    NodeSeen {
                        first: hb,
                        last: hb,
                        restarts: 0,
                    },
                );
            }
        }
    }
}

// ---- The judgement ----

/// What the instance should be running.
#[derive(Debug, Clone)]
pub struct Expected {
    pub nodes: Vec<&'static str>,
    pub sim: bool,
    pub rate_hz: f64,
    pub heartbeat_hz: f64,
    /// A topic silent for longer than this is a problem [ns]: the supervisor's freshness
    /// limit, and never under ten periods.
    pub silent_ns: u64,
    pub build: String,
}

impl Expected {
    pub fn from_config(cfg: &qolo_config::Config) -> Expected {
        use qolo_config::Backend;
        let sim = cfg.sensors.backend == Backend::Sim
            || cfg.safety.brake == Backend::Sim
            || cfg.motor.backend == Backend::Sim;
        let mut nodes: Vec<&'static str> = Vec::new();
        if sim {
            nodes.push(node::SIM);
        }
        if cfg.logger.enabled {
            nodes.push(node::LOGGER);
        }
        nodes.extend(node::CONTROL);
        Expected {
            nodes,
            sim,
            rate_hz: cfg.mesh.rate_hz,
            heartbeat_hz: cfg.mesh.heartbeat_hz,
            silent_ns: ((cfg.safety.stale_ms * 1e6) as u64).max(10 * cfg.mesh.period_ns()),
            build: env!("CARGO_PKG_VERSION").into(),
        }
    }
}

#[derive(Debug, Serialize)]
pub struct NodeReport {
    pub node: String,
    pub alive: bool,
    pub pid: u32,
    pub restarts: u32,
    pub build: String,
    pub build_mismatch: bool,
    pub state: String,
    pub heartbeat_age_ms: Option<f64>,
    pub cycle_hz: Option<f64>,
    pub deadline_misses: u64,
    pub cycle_mean_us: f64,
    pub cycle_max_us: f64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub latency_max_us: f64,
    pub lost_samples: u64,
}

#[derive(Debug, Serialize)]
pub struct TopicReport {
    pub topic: &'static str,
    pub rate_hz: f64,
    pub expected_hz: f64,
    pub jitter_rms_ms: f64,
    pub jitter_max_ms: f64,
    pub last_age_ms: Option<f64>,
    pub ok: bool,
}

#[derive(Debug, Serialize)]
pub struct Check {
    pub check: &'static str,
    /// "ok", "warn" (reported, does not make the instance unhealthy) or "fail".
    pub level: &'static str,
    pub detail: String,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub instance: String,
    pub healthy: bool,
    /// One line per problem, the worst first.
    pub problems: Vec<String>,
    pub nodes: Vec<NodeReport>,
    pub topics: Vec<TopicReport>,
    pub safety: Option<Value>,
    pub wheels: Option<Value>,
    pub doctor: Vec<Check>,
}

fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}
fn us(ns: u64) -> f64 {
    ns as f64 / 1e3
}

/// Judges one window of observations at `now_ns` (CLOCK_MONOTONIC, as the stamps).
pub fn judge(
    instance: &str,
    obs: &Observed,
    exp: &Expected,
    window_ns: u64,
    now_ns: u64,
    doctor: Vec<Check>,
) -> Report {
    let mut problems = Vec::new();
    let nodes = judge_nodes(obs, exp, window_ns, now_ns, &mut problems);
    let topics = judge_topics(obs, exp, now_ns, &mut problems);
    if let Some(s) = &obs.status {
        safety_problems(s, &mut problems);
    }
    if let Some(w) = &obs.wheels {
        motor_problems(w, &mut problems);
    }
    for c in &doctor {
        if c.level == "fail" {
            problems.push(format!("{}: {}", c.check, c.detail));
        }
    }
    Report {
        instance: instance.into(),
        healthy: problems.is_empty(),
        problems,
        nodes,
        topics,
        safety: obs.status.as_ref().map(unsealed),
        wheels: obs.wheels.as_ref().map(unsealed),
        doctor,
    }
}

/// A message as recorded, without its seal: a report shows what it said, not its tag.
fn unsealed<T: Recorded>(m: &T) -> Value {
    let mut v = json::encode(m);
    if let Some(o) = v.as_object_mut() {
        o.remove("auth_tag");
    }
    v
}

/// Every expected node, then every other that sent a heartbeat; their problems in that order.
fn judge_nodes(
    obs: &Observed,
    exp: &Expected,
    window_ns: u64,
    now_ns: u64,
    problems: &mut Vec<String>,
) -> Vec<NodeReport> {
    let mut names: Vec<String> = exp.nodes.iter().map(|n| n.to_string()).collect();
    for n in obs.nodes.keys() {
        if !names.contains(n) {
            names.push(n.clone());
        }
    }
    let mut nodes = Vec::new();
    for name in names {
        let seen = obs.nodes.get(&name);
        let r = match seen {
            None => NodeReport::unheard(&name),
            Some(s) => NodeReport::heard(&name, s, obs, exp, now_ns),
        };
        problems.extend(node_problems(&name, seen, &r, obs, exp, window_ns));
        nodes.push(r);
    }
    nodes
}

impl NodeReport {
    /// A node no heartbeat was heard from.
    fn unheard(name: &str) -> NodeReport {
        NodeReport {
            node: name.to_string(),
            alive: false,
            pid: 0,
            restarts: 0,
            build: String::new(),
            build_mismatch: false,
            state: "no heartbeat".into(),
            heartbeat_age_ms: None,
            cycle_hz: None,
            deadline_misses: 0,
            cycle_mean_us: 0.0,
            cycle_max_us: 0.0,
            latency_p50_us: 0.0,
            latency_p99_us: 0.0,
            latency_max_us: 0.0,
            lost_samples: 0,
        }
    }

    /// A node as its newest heartbeat says, alive while that is recent and its pid lives.
    fn heard(name: &str, s: &NodeSeen, obs: &Observed, exp: &Expected, now_ns: u64) -> NodeReport {
        let hb_dead_ns = (HEARTBEAT_PERIODS_DEAD * 1e9 / exp.heartbeat_hz) as u64;
        let hb = &s.last;
        let age_ns = now_ns.saturating_sub(hb.header.stamp_ns);
        let pid_alive = obs.live.iter().any(|(p, _)| *p == hb.pid);
        let dt_ns = hb.header.stamp_ns.saturating_sub(s.first.header.stamp_ns);
        let build = String::from_utf8_lossy(&hb.build)
            .trim_end_matches('\0')
            .to_string();
        NodeReport {
            node: name.to_string(),
            alive: age_ns <= hb_dead_ns && pid_alive,
            pid: hb.pid,
            restarts: s.restarts,
            build_mismatch: build != exp.build,
            build,
            state: hb
                .node_state()
                .map(|s| s.name().to_string())
                .unwrap_or_else(|| hb.state.to_string()),
            heartbeat_age_ms: Some(ms(age_ns)),
            cycle_hz: (dt_ns > 0)
                .then(|| hb.cycles.saturating_sub(s.first.cycles) as f64 / (dt_ns as f64 / 1e9)),
            deadline_misses: hb.deadline_misses,
            cycle_mean_us: us(hb.cycle_mean_ns),
            cycle_max_us: us(hb.cycle_max_ns),
            latency_p50_us: us(hb.latency_p50_ns),
            latency_p99_us: us(hb.latency_p99_ns),
            latency_max_us: us(hb.latency_max_ns),
            lost_samples: hb.lost_samples,
        }
    }
}

/// An expected node that is dead is its one problem; a live node (expected or not) has one
/// for each restart count, foreign build and state other than running.
fn node_problems(
    name: &str,
    seen: Option<&NodeSeen>,
    r: &NodeReport,
    obs: &Observed,
    exp: &Expected,
    window_ns: u64,
) -> Vec<String> {
    let mut problems = Vec::new();
    let expected = exp.nodes.contains(&name);
    if expected && !r.alive {
        problems.push(match seen {
            None => format!(
                "{name}: dead (no heartbeat in {:.1} s)",
                window_ns as f64 / 1e9
            ),
            Some(s) => format!(
                "{name}: dead (pid {} {}, last heartbeat {:.0} ms ago)",
                s.last.pid,
                if obs.live.iter().any(|(p, _)| *p == s.last.pid) {
                    "alive but silent"
                } else {
                    "gone"
                },
                r.heartbeat_age_ms.unwrap_or(0.0)
            ),
        });
    } else if r.alive {
        if r.restarts > 0 {
            problems.push(format!(
                "{name}: restarted {} time(s) in the window",
                r.restarts
            ));
        }
        if r.build_mismatch {
            problems.push(format!(
                "{name}: build {} where this qolo is {}",
                r.build, exp.build
            ));
        }
        if r.state != NodeState::Running.name() {
            problems.push(format!("{name}: {}", r.state));
        }
    }
    problems
}

/// Every tapped topic but the heartbeats (and the sim's, without the sim), in the contract's
/// order.
fn judge_topics(
    obs: &Observed,
    exp: &Expected,
    now_ns: u64,
    problems: &mut Vec<String>,
) -> Vec<TopicReport> {
    let mut topics = Vec::new();
    for (topic, sim_only) in tapped_topics() {
        if topic == Heartbeat::SERVICE || (sim_only && !exp.sim) {
            continue;
        }
        let t = obs.topics.get(topic).cloned().unwrap_or_default();
        let (r, problem) = judge_topic(topic, &t, exp, now_ns);
        problems.extend(problem);
        topics.push(r);
    }
    topics
}
/// One topic's rate, jitter and age; its problem: silent (never heard, or for longer than
/// the freshness limit), else a rate outside the band.
fn judge_topic(
    topic: &'static str,
    t: &TopicSeen,
    exp: &Expected,
    now_ns: u64,
) -> (TopicReport, Option<String>) {
    let span_ns = t.last_stamp_ns.saturating_sub(t.first_stamp_ns);
    let rate_hz = if t.count > 1 && span_ns > 0 {
        (t.count - 1) as f64 / (span_ns as f64 / 1e9)
    } else {
        0.0
    };
    let last_age_ns = (t.count > 0).then(|| now_ns.saturating_sub(t.last_stamp_ns));
    let fresh = last_age_ns.is_some_and(|a| a <= exp.silent_ns);
    let in_band = (rate_hz / exp.rate_hz - 1.0).abs() <= RATE_BAND;
    let r = TopicReport {
        topic,
        rate_hz,
        expected_hz: exp.rate_hz,
        jitter_rms_ms: if t.count > 1 {
            (t.sq_jitter_ns2 / (t.count - 1) as f64).sqrt() / 1e6
        } else {
            0.0
        },
        jitter_max_ms: ms(t.max_jitter_ns),
        last_age_ms: last_age_ns.map(ms),
        ok: fresh && in_band,
    };
    let problem = if !fresh {
        Some(match r.last_age_ms {
            None => format!("{topic}: silent"),
            Some(a) => format!("{topic}: silent for {a:.0} ms"),
        })
    } else if !in_band {
        Some(format!(
            "{topic}: {:.1} Hz, outside {:.0} Hz +- {:.0} %",
            rate_hz,
            exp.rate_hz,
            RATE_BAND * 100.0
        ))
    } else {
        None
    };
    (r, problem)
}

/// The supervisor's faults: the latched ones (with how to clear them), then the others
/// active.
fn safety_problems(s: &SafetyStatus, problems: &mut Vec<String>) {
    for f in names_of(s.latched_faults, &fault::NAMES) {
        problems.push(format!(
            "safety: fault {f} latched (reset input with neutral intent clears it)"
        ));
    }
    for f in names_of(s.active_faults & !s.latched_faults, &fault::NAMES) {
        problems.push(format!("safety: fault {f} active"));
    }
}

/// The motor's CAN bus when it is not error active, then each drive in fault or silent.
fn motor_problems(w: &WheelState, problems: &mut Vec<String>) {
    let bus = w.bus();
    if bus != Some(BusState::ErrorActive) {
        problems.push(format!(
            "motor: CAN bus {} (tx errors {}, error frames {})",
            bus.map_or("?", BusState::name),
            w.tx_errors,
            w.bus_errors
        ));
    }
    for (side, wheel) in ["left", "right"].iter().zip(w.wheel.iter()) {
        if wheel.fault || wheel.stale {
            problems.push(format!(
                "motor: {side} drive {}",
                if wheel.fault { "in fault" } else { "silent" }
            ));
        }
    }
}

// ---- The doctor: the machine under the mesh ----

fn doctor(instance: &str, cfg: &qolo_config::Config, obs: &Observed) -> Vec<Check> {
    let mut out = Vec::new();
    let mut add = |check, level, detail: String| {
        out.push(Check {
            check,
            level,
            detail,
        })
    };
    match qolo_mesh::free_mb(std::path::Path::new("/dev/shm")) {
        Some(free_mb) => {
            let level = if free_mb < 64 { "fail" } else { "ok" };
            add("/dev/shm", level, format!("{free_mb} MB free"));
        }
        None => add("/dev/shm", "fail", "cannot read its size".into()),
    }
    add(
        "stale iceoryx2 nodes",
        if obs.dead_nodes == 0 { "ok" } else { "warn" },
        format!(
            "{} dead node(s) left resources (the next process to join removes them, or qolo clean)",
            obs.dead_nodes
        ),
    );
    // shared memory others than the mesh's user and group can read or write
    let prefix = format!("iox2_{instance}_");
    let open: Vec<String> = std::fs::read_dir("/dev/shm")
        .map(|d| {
            use std::os::unix::fs::PermissionsExt;
            d.filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .filter(|e| {
                    e.metadata()
                        .is_ok_and(|m| m.permissions().mode() & 0o007 != 0)
                })
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    add(
        "shared memory permissions",
        if open.is_empty() { "ok" } else { "fail" },
        if open.is_empty() {
            "no file of the instance is open to other users".into()
        } else {
            format!(
                "{} file(s) open to other users, e.g. {}",
                open.len(),
                open[0]
            )
        },
    );
    // real-time: what the control processes actually run with
    let mut rt = Vec::new();
    for n in node::CONTROL {
        if let Some(s) = obs.nodes.get(n) {
            let policy = std::fs::read_to_string(format!("/proc/{}/stat", s.last.pid))
                .ok()
                .and_then(|st| {
                    let tail = st.rsplit_once(')')?.1.to_string();
                    // fields after the command: state is field 3; rt_priority 40, policy 41
                    let f: Vec<&str> = tail.split_whitespace().collect();
                    Some((f.get(37)?.to_string(), f.get(38)?.to_string()))
                });
            if let Some((prio, policy)) = policy {
                rt.push(format!(
                    "{n} {}{}",
                    match policy.as_str() {
                        "1" => "FIFO ",
                        "2" => "RR ",
                        _ => "other",
                    },
                    if policy == "1" || policy == "2" {
                        prio
                    } else {
                        String::new()
                    }
                ));
            }
        }
    }
    let all_rt = rt.iter().all(|r| !r.contains("other"));
    add(
        "real-time",
        match (all_rt, cfg.realtime.required) {
            (true, _) => "ok",
            (false, true) => "fail",
            (false, false) => "warn",
        },
        format!(
            "{} (realtime.required = {})",
            if rt.is_empty() {
                "no control process seen".into()
            } else {
                rt.join(", ")
            },
            cfg.realtime.required
        ),
    );
    let governors: Vec<String> = (0..64)
        .filter_map(|c| {
            std::fs::read_to_string(format!(
                "/sys/devices/system/cpu/cpu{c}/cpufreq/scaling_governor"
            ))
            .ok()
            .map(|g| format!("cpu{c} {}", g.trim()))
        })
        .collect();
    add(
        "cpu governor",
        if governors.iter().all(|g| g.ends_with("performance")) {
            "ok"
        } else {
            "warn"
        },
        if governors.is_empty() {
            "not reported by this machine (a VM)".into()
        } else {
            governors.join(", ")
        },
    );
    if cfg.motor.backend == qolo_config::Backend::Hardware {
        let iface = &cfg.motor.interface;
        let state = std::fs::read_to_string(format!("/sys/class/net/{iface}/operstate"))
            .map(|s| s.trim().to_string());
        match state {
            Ok(s) if s == "up" || s == "unknown" => {
                add("CAN interface", "ok", format!("{iface} {s}"))
            }
            Ok(s) => add(
                "CAN interface",
                "fail",
                format!("{iface} is {s}: ip link set {iface} up"),
            ),
            Err(_) => add("CAN interface", "fail", format!("{iface} does not exist")),
        }
    }
    out
}

// ---- The commands ----

struct Monitor {
    mesh: Mesh,
    taps: Vec<Box<dyn Tap>>,
    status: Sub<SafetyStatus>,
    wheels: Sub<WheelState>,
    heartbeats: Sub<Heartbeat>,
    period_ns: u64,
    /// Dead nodes found before this monitor joined (its join cleans them up).
    dead_before: usize,
    /// The instance's launcher went away while listening.
    launcher_gone: bool,
}

impl Monitor {
    fn attach(
        common: &CommonArgs,
        cfg: &qolo_config::Config,
        exp: &Expected,
    ) -> Result<Monitor, String> {
        if qolo_mesh::launcher_of(&common.instance).is_none() {
            return Err(format!(
                "instance {:?} is not running (no launcher holds it): start it with qolo up, or qolo mesh on the device",
                common.instance
            ));
        }
        // counted before joining: joining removes what dead nodes left
        let dead_before = qolo_mesh::instance_config(&common.instance)
            .map(|c| qolo_mesh::dead_nodes(&c))
            .unwrap_or(0);
        let mesh = Mesh::join(
            &format!("monitor{}", std::process::id()),
            &common.instance,
            &cfg.mesh,
        )
        .map_err(|e| e.to_string())?;
        let mut taps = Vec::new();
        for (topic, sim_only) in tapped_topics() {
            // the status and the wheels are read typed, one subscriber each
            if [
                Heartbeat::SERVICE,
                SafetyStatus::SERVICE,
                WheelState::SERVICE,
            ]
            .contains(&topic)
                || (sim_only && !exp.sim)
            {
                continue;
            }
            taps.push(tap(&mesh, topic)?);
        }
        let status = mesh
            .monitor_subscriber::<SafetyStatus>(64)
            .map_err(|e| e.to_string())?;
        let wheels = mesh
            .monitor_subscriber::<WheelState>(64)
            .map_err(|e| e.to_string())?;
        let heartbeats = mesh
            .monitor_subscriber::<Heartbeat>(64)
            .map_err(|e| e.to_string())?;
        Ok(Monitor {
            mesh,
            taps,
            status,
            wheels,
            heartbeats,
            period_ns: cfg.mesh.period_ns(),
            dead_before,
            launcher_gone: false,
        })
    }

    /// Listens for `window` (or until `stop` says so) and returns what it heard.
    fn listen(&mut self, window: Duration, stop: &mut dyn FnMut() -> bool) -> Observed {
        let mut obs = Observed::default();
        let end = Instant::now() + window;
        while Instant::now() < end && self.mesh.running() && !stop() {
            std::thread::sleep(POLL);
            for t in self.taps.iter_mut() {
                let service = t.service();
                let period = self.period_ns;
                t.drain(false, &mut |h, _| obs.topic(service, h, period));
            }
            let period = self.period_ns;
            self.status.drain(|m| {
                obs.topic(SafetyStatus::SERVICE, &m.header, period);
                obs.status = Some(*m);
            });
            self.wheels.drain(|m| {
                obs.topic(WheelState::SERVICE, &m.header, period);
                obs.wheels = Some(*m);
            });
            self.heartbeats.drain(|hb| obs.heartbeat(*hb));
            obs.end_ns = now_ns();
            // a monitor leaves with its launcher: left attached, it would keep the next
            // launcher from starting (it refuses processes it does not own)
            if qolo_mesh::launcher_of(self.mesh.instance()).is_none() {
                self.launcher_gone = true;
                break;
            }
        }
        if obs.end_ns == 0 {
            obs.end_ns = now_ns();
        }
        // our own monitor nodes are not part of the mesh
        obs.nodes.retain(|n, _| !n.starts_with("monitor"));
        let config = qolo_mesh::instance_config(self.mesh.instance()).ok();
        if let Some(c) = config {
            obs.live = qolo_mesh::live_nodes(&c);
            obs.dead_nodes = qolo_mesh::dead_nodes(&c) + std::mem::take(&mut self.dead_before);
        }
        obs
    }
}

fn load(common: &CommonArgs, what: &str) -> Result<qolo_config::Config, ExitCode> {
    qolo_mesh::load_config(common.config.as_deref()).map_err(|e| {
        eprintln!("qolo {what}: {e}");
        ExitCode::from(2)
    })
}

/// `qolo health`: exit 0 only when everything is healthy, 1 when not, 2 when it cannot tell.
pub fn health(args: HealthArgs) -> ExitCode {
    let cfg = match load(&args.common, "health") {
        Ok(c) => c,
        Err(code) => return code,
    };
    let exp = Expected::from_config(&cfg);
    let mut mon = match Monitor::attach(&args.common, &cfg, &exp) {
        Ok(m) => m,
        Err(e) => {
            eprintln!("qolo health: {e}");
            return ExitCode::from(2);
        }
    };
    // at least one and a half heartbeat periods: every live node is heard at least once
    let window = Duration::from_secs_f64(args.window_s.max(1.5 / cfg.mesh.heartbeat_hz));
    if args.watch {
        let instance = args.common.instance.clone();
        return crate::observe::health_view::watch(&mut |stop| {
            // a monitor leaves with its instance's launcher: left attached, it would keep
            // the next launcher from starting (it refuses processes it does not own)
            let obs = mon.listen(window, stop);
            if !mon.mesh.running() {
                return Err("stopped by a signal".into());
            }
            if mon.launcher_gone {
                return Err(format!(
                    "instance {instance:?} stopped (its launcher is gone)"
                ));
            }
            let doc = doctor(&args.common.instance, &cfg, &obs);
            Ok(judge(
                &args.common.instance,
                &obs,
                &exp,
                window.as_nanos() as u64,
                obs.end_ns,
                doc,
            ))
        });
    }
    let obs = mon.listen(window, &mut || false);
    if mon.launcher_gone {
        eprintln!(
            "qolo health: instance {:?} stopped while listening (its launcher is gone)",
            args.common.instance
        );
        return ExitCode::from(2);
    }
    let doc = doctor(&args.common.instance, &cfg, &obs);
    let report = judge(
        &args.common.instance,
        &obs,
        &exp,
        window.as_nanos() as u64,
        obs.end_ns,
        doc,
    );
    if args.json {
        match serde_json::to_string(&report) {
            Ok(s) => say!("{s}"),
            Err(e) => {
                eprintln!("qolo health: {e}");
                return ExitCode::from(2);
            }
        }
    } else {
        for line in crate::observe::health_view::text(&report) {
            say!("{line}");
        }
    }
    if report.healthy {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

fn attach_one(
    common: &CommonArgs,
    topic: &str,
    what: &str,
) -> Result<(Mesh, Box<dyn Tap>), ExitCode> {
    let cfg = load(common, what)?;
    if qolo_mesh::launcher_of(&common.instance).is_none() {
        eprintln!(
            "qolo {what}: instance {:?} is not running (no launcher holds it): start it with qolo up",
            common.instance
        );
        return Err(ExitCode::from(2));
    }
    let mesh = Mesh::join(
        &format!("monitor{}", std::process::id()),
        &common.instance,
        &cfg.mesh,
    )
    .map_err(|e| {
        eprintln!("qolo {what}: {e}");
        ExitCode::from(2)
    })?;
    let t = tap(&mesh, topic).map_err(|e| {
        eprintln!("qolo {what}: {e}");
        ExitCode::from(2)
    })?;
    Ok((mesh, t))
}

/// `qolo echo TOPIC`: every sample as one JSON line, in its recorded form.
pub fn echo(args: EchoArgs) -> ExitCode {
    let (mesh, mut t) = match attach_one(&args.common, &args.topic, "echo") {
        Ok(x) => x,
        Err(code) => return code,
    };
    let mut n = 0u64;
    let limit = args.count.unwrap_or(u64::MAX);
    let mut polls = 0u64;
    while mesh.running() && n < limit {
        std::thread::sleep(POLL);
        polls += 1;
        if polls.is_multiple_of(5) && qolo_mesh::launcher_of(&args.common.instance).is_none() {
            eprintln!("qolo echo: the instance stopped (its launcher is gone)");
            return ExitCode::FAILURE;
        }
        let mut closed = false;
        t.drain(true, &mut |_, v| {
            if n >= limit || closed {
                return;
            }
            use std::io::Write;
            let line = v.map(|v| v.to_string()).unwrap_or_default();
            if writeln!(std::io::stdout(), "{line}").is_err() {
                closed = true;
            }
            n += 1;
        });
        if closed {
            break;
        }
    }
    ExitCode::SUCCESS
}

/// `qolo hz TOPIC`: rate and interval statistics per window, from the samples' own stamps.
pub fn hz(args: HzArgs) -> ExitCode {
    let (mesh, mut t) = match attach_one(&args.common, &args.topic, "hz") {
        Ok(x) => x,
        Err(code) => return code,
    };
    let window = Duration::from_secs_f64(args.window_s);
    let mut reports = 0;
    while mesh.running() && args.count.is_none_or(|c| reports < c) {
        if qolo_mesh::launcher_of(&args.common.instance).is_none() {
            eprintln!("qolo hz: the instance stopped (its launcher is gone)");
            return ExitCode::FAILURE;
        }
        let end = Instant::now() + window;
        let mut stamps: Vec<u64> = Vec::new();
        while Instant::now() < end && mesh.running() {
            std::thread::sleep(POLL);
            t.drain(false, &mut |h, _| stamps.push(h.stamp_ns));
            if qolo_mesh::launcher_of(&args.common.instance).is_none() {
                eprintln!("qolo hz: the instance stopped (its launcher is gone)");
                return ExitCode::FAILURE;
            }
        }
        let dts: Vec<f64> = stamps
            .windows(2)
            .map(|w| (w[1].saturating_sub(w[0])) as f64 / 1e6)
            .collect();
        if dts.is_empty() {
            say!("{}: no samples in {:.1} s", t.service(), args.window_s);
        } else {
            let mean = dts.iter().sum::<f64>() / dts.len() as f64;
            let sd =
                (dts.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / dts.len() as f64).sqrt();
            let min = dts.iter().cloned().fold(f64::INFINITY, f64::min);
            let max = dts.iter().cloned().fold(0.0, f64::max);
            say!(
                "{}: {:.1} Hz  interval mean {mean:.3} ms  min {min:.3}  max {max:.3}  std dev {sd:.3}  ({} samples)",
                t.service(),
                1e3 / mean,
                stamps.len()
            );
        }
        reports += 1;
    }
    ExitCode::SUCCESS
}

#[cfg(test)]
mod tests {
    use super::*;

    fn exp() -> Expected {
        Expected {
            nodes: vec![
                node::SIM,
                node::LOGGER,
                node::SENSORS,
                node::INTENT,
                node::SAFETY,
                node::MOTOR,
            ],
            sim: true,
            rate_hz: 400.0,
            heartbeat_hz: 10.0,
            silent_ns: 25_000_000,
            build: "0.1.0".into(),
        }
    }

    /// A healthy second: every node's heartbeat at 10 Hz, every topic at 400 Hz, ending at
    /// `end_ns`.
    fn healthy(end_ns: u64) -> Observed {
        let mut obs = Observed::default();
        for (i, n) in exp().nodes.iter().enumerate() {
            let pid = 100 + i as u32;
            obs.live.push((pid, n.to_string()));
            for k in 0..10u64 {
                obs.heartbeat(Heartbeat {
                    header: Header {
                        seq: k,
                        epoch: 7 + i as u64,
                        stamp_ns: end_ns - 1_000_000_000 + k * 100_000_000,
                        origin_ns: 0,
                    },
                    node: fixed_str(n),
                    pid,
                    state: 1,
                    build: fixed_str("0.1.0"),
                    cycles: k * 40,
                    ..Default::default()
                });
            }
        }
        for (t, _) in tapped_topics() {
            for k in 0..400u64 {
                let h = Header {
                    seq: k,
                    epoch: 1,
                    stamp_ns: end_ns - 1_000_000_000 + k * 2_500_000,
                    origin_ns: 0,
                };
                obs.topic(t, &h, 2_500_000);
            }
        }
        obs
    }

    const END: u64 = 10_000_000_000;

    #[test]
    fn a_healthy_window_is_healthy() {
        let r = judge(
            "i",
            &healthy(END),
            &exp(),
            1_000_000_000,
            END + 5_000_000,
            vec![],
        );
        assert!(r.healthy, "{:?}", r.problems);
        let safety = r.nodes.iter().find(|n| n.node == "safety").unwrap();
        assert!((safety.cycle_hz.unwrap() - 400.0).abs() < 1.0);
        assert!(r
            .topics
            .iter()
            .all(|t| t.ok && (t.rate_hz - 400.0).abs() < 1.0));
    }

    #[test]
    fn a_killed_node_is_named_dead() {
        // no heartbeat for the last 400 ms, and its pid is gone
        let mut obs = healthy(END);
        obs.live.retain(|(_, n)| n != "motor");
        let r = judge("i", &obs, &exp(), 1_000_000_000, END + 300_000_000, vec![]);
        assert!(!r.healthy);
        assert!(
            r.problems
                .iter()
                .any(|p| p.starts_with("motor: dead (pid 105 gone")),
            "{:?}",
            r.problems
        );
        // a pid that lives on but stopped its heartbeats is dead too, and says so
        let obs = healthy(END);
        let r = judge("i", &obs, &exp(), 1_000_000_000, END + 400_000_000, vec![]);
        assert!(
            r.problems.iter().any(|p| p.contains("alive but silent")),
            "{:?}",
            r.problems
        );
        // a node never heard is dead
        let mut obs = healthy(END);
        obs.nodes.remove("intent");
        let r = judge("i", &obs, &exp(), 1_000_000_000, END, vec![]);
        assert!(
            r.problems
                .iter()
                .any(|p| p.starts_with("intent: dead (no heartbeat")),
            "{:?}",
            r.problems
        );
    }

    #[test]
    fn the_dead_limit_is_three_heartbeat_periods() {
        for (age_ms, alive) in [(100, true), (299, true), (301, false)] {
            let obs = healthy(END);
            // only the newest heartbeat counts
            let r = judge(
                "i",
                &obs,
                &exp(),
                1_000_000_000,
                END - 100_000_000 + age_ms * 1_000_000,
                vec![],
            );
            let s = r.nodes.iter().find(|n| n.node == "sensors").unwrap();
            assert_eq!(s.alive, alive, "{age_ms} ms");
        }
    }

    #[test]
    fn slow_silent_and_restarted_are_problems() {
        let mut obs = healthy(END);
        // torso at 300 Hz
        let t = obs.topics.get_mut(TorsoSample::SERVICE).unwrap();
        t.count = 301;
        let r = judge("i", &obs, &exp(), 1_000_000_000, END, vec![]);
        assert!(
            r.problems
                .iter()
                .any(|p| p.starts_with("qolo/sensors/torso: 300.8 Hz, outside 400 Hz")),
            "{:?}",
            r.problems
        );
        // wheels silent since 100 ms
        let r = judge(
            "i",
            &healthy(END),
            &exp(),
            1_000_000_000,
            END + 100_000_000,
            vec![],
        );
        assert!(
            r.problems
                .iter()
                .any(|p| p.starts_with("qolo/motor/wheels: silent for 10")),
            "{:?}",
            r.problems
        );
        // a new epoch: restarted
        let mut obs = healthy(END);
        let mut hb = obs.nodes["safety"].last;
        hb.header.epoch += 1000;
        obs.heartbeat(hb);
        let r = judge("i", &obs, &exp(), 1_000_000_000, END, vec![]);
        assert!(
            r.problems
                .iter()
                .any(|p| p == "safety: restarted 1 time(s) in the window"),
            "{:?}",
            r.problems
        );
    }

    #[test]
    fn faults_bus_and_build_are_problems() {
        let mut obs = healthy(END);
        obs.status = Some(SafetyStatus {
            latched_faults: fault::DRIVE_FAULT,
            active_faults: fault::CAN_BUS,
            ..Default::default()
        });
        obs.wheels = Some(WheelState {
            bus_state: 2,
            ..Default::default()
        });
        let mut hb = obs.nodes["intent"].last;
        hb.build = fixed_str("0.0.9");
        obs.heartbeat(hb);
        let r = judge(
            "i",
            &obs,
            &exp(),
            1_000_000_000,
            END,
            vec![Check {
                check: "real-time",
                level: "warn",
                detail: "x".into(),
            }],
        );
        let p = r.problems.join("\n");
        for want in [
            "fault drive_fault latched",
            "fault can_bus active",
            "CAN bus error_passive",
            "intent: build 0.0.9",
        ] {
            assert!(p.contains(want), "{want}: {p}");
        }
        // a warning of the doctor is shown, not judged
        assert!(!p.contains("real-time"));
        assert_eq!(
            r.safety.unwrap()["latched_faults"],
            serde_json::json!(["drive_fault"])
        );
    }
}
