//! `qolo bench`: the 400 Hz chain measured beside its floors and its peer, in one run.
//!
//! Runs, one after the other so that they never share the two cores: the mesh on the sim
//! (`qolo-bench-mesh`), the bare iceoryx2 chain woken as iceoryx2 wakes natively (its datagram
//! event, and its semaphore event), as the mesh once waited (ppoll) and as the mesh waits now
//! (its futex words: the mesh's floor) (`qolo-bench-chain`), the same cores chained by calls in one process
//! (`qolo-bench-inproc`) and the Unix-socket peer (`qolo-bench-chain --transport uds`).
//! Prints a table and the targets as ratios of figures of this one run: the VMs are
//! noisy, absolute figures from different hours do not compare.

use qolo_bench::{ChainReport, MeshRun};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode, Stdio};

/// Options of `qolo bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Config of the mesh (deploy/config/vm.toml on these VMs; its rate is set per run).
    #[arg(long, default_value = "deploy/config/vm.toml")]
    pub config: PathBuf,
    /// Measured time of each run [s], 1 to 3600 (600 for the ten-minute CAN gap check).
    #[arg(long, default_value_t = 20.0)]
    pub duration_s: f64,
    /// Control rate [Hz] of the main runs, 50 to 1000.
    #[arg(long, default_value_t = 400.0)]
    pub rate_hz: f64,
    /// Also run everything with SCHED_FIFO (the mesh with --realtime, the floors and the peer
    /// at the motor's [realtime] priority).
    #[arg(long)]
    pub realtime: bool,
    /// Also the scaling runs: the mesh and the bare chain at 100 and 1000 Hz, the bare chain
    /// and the peer with 32 and 64 torso channels.
    #[arg(long)]
    pub scaling: bool,
    /// Only the mesh, no floors and no peer.
    #[arg(long)]
    pub mesh_only: bool,
    /// Write every run's figures, the machine and the targets as JSON to this file.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One run to make.
#[derive(Debug, Clone)]
struct Plan {
    what: &'static str,
    rate_hz: f64,
    channels: usize,
    fifo: i32,
}

/// A run's outcome: the figures, or why there are none.
#[derive(Debug, serde::Serialize)]
struct Done {
    what: String,
    rate_hz: f64,
    channels: usize,
    fifo_priority: i32,
    report: Option<ChainReport>,
    ready_s: Option<f64>,
    error: Option<String>,
}

/// A target of the issue, judged on this run's figures.
#[derive(Debug, serde::Serialize)]
struct Target {
    name: String,
    measured: String,
    met: Option<bool>,
}

fn bin_dir() -> Result<PathBuf, String> {
    let exe = std::env::current_exe().map_err(|e| format!("cannot find my own binary: {e}"))?;
    exe.parent()
        .map(Path::to_path_buf)
        .ok_or_else(|| "cannot find the directory of my own binary".into())
}

fn check(a: &BenchArgs) -> Result<(), String> {
    let ok = |x: f64, lo: f64, hi: f64| x.is_finite() && (lo..=hi).contains(&x);
    if !ok(a.duration_s, 1.0, 3600.0) {
        return Err(format!("--duration-s {}: must be 1 to 3600", a.duration_s));
    }
    if !ok(a.rate_hz, 50.0, 1000.0) {
        return Err(format!("--rate-hz {}: must be 50 to 1000", a.rate_hz));
    }
    if !a.config.is_file() {
        return Err(format!(
            "--config {}: no such file (run from the repository, or name the config)",
            a.config.display()
        ));
    }
    qolo_mesh::load_config(Some(&a.config))?;
    Ok(())
}

fn plans(a: &BenchArgs, fifo: i32) -> Vec<Plan> {
    let p = |what, rate_hz, channels, fifo| Plan {
        what,
        rate_hz,
        channels,
        fifo,
    };
    let mut v = Vec::new();
    let prios: Vec<i32> = if a.realtime { vec![0, fifo] } else { vec![0] };
    for prio in prios {
        v.push(p("mesh", a.rate_hz, 10, prio));
        if !a.mesh_only {
            v.push(p("iceoryx2", a.rate_hz, 10, prio));
            v.push(p("iceoryx2-ppoll", a.rate_hz, 10, prio));
            v.push(p("iceoryx2-futex", a.rate_hz, 10, prio));
            v.push(p("iceoryx2-semaphore", a.rate_hz, 10, prio));
            v.push(p("inproc", a.rate_hz, 10, prio));
            v.push(p("uds", a.rate_hz, 10, prio));
        }
    }
    if a.scaling {
        for rate in [100.0, 1000.0] {
            v.push(p("mesh", rate, 10, 0));
            if !a.mesh_only {
                v.push(p("iceoryx2", rate, 10, 0));
                v.push(p("inproc", rate, 10, 0));
            }
        }
        if !a.mesh_only {
            for channels in [32, 64] {
                v.push(p("iceoryx2", a.rate_hz, channels, 0));
                v.push(p("uds", a.rate_hz, channels, 0));
            }
        }
    }
    v
}

/// Runs one plan; its progress goes to our stderr, its figures come on its stdout.
fn run_one(a: &BenchArgs, p: &Plan, bins: &Path) -> Done {
    let secs = format!("{}", a.duration_s);
    let rate = format!("{}", p.rate_hz);
    let mut cmd = match p.what {
        "mesh" => {
            let mut c = Command::new(bins.join("qolo-bench-mesh"));
            c.arg("--config").arg(&a.config);
            c.args(["--rate-hz", &rate, "--duration-s", &secs]);
            if p.fifo > 0 {
                c.arg("--realtime");
            }
            c
        }
        "inproc" => {
            let mut c = Command::new(bins.join("qolo-bench-inproc"));
            c.arg("--config").arg(&a.config);
            c.args(["--rate-hz", &rate, "--duration-s", &secs]);
            if p.fifo > 0 {
                c.args(["--fifo-priority", &p.fifo.to_string()]);
            }
            c
        }
        transport => {
            let mut c = Command::new(bins.join("qolo-bench-chain"));
            c.args([
                "--transport",
                transport,
                "--rate-hz",
                &rate,
                "--duration-s",
                &secs,
            ]);
            c.args(["--channels", &p.channels.to_string()]);
            c.args(["--fifo-priority", &p.fifo.to_string()]);
            c
        }
    };
    cmd.stdin(Stdio::null()).stderr(Stdio::inherit());
    qolo_mesh::die_with_parent(&mut cmd);
    let mut done = Done {
        what: p.what.to_string(),
        rate_hz: p.rate_hz,
        channels: p.channels,
        fifo_priority: p.fifo,
        report: None,
        ready_s: None,
        error: None,
    };
    let out = match cmd.output() {
        Ok(o) => o,
        Err(e) => {
            done.error = Some(format!("cannot start {:?}: {e}", cmd.get_program()));
            return done;
        }
    };
    let text = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        done.error = Some(format!("{:?} failed: {}", cmd.get_program(), out.status));
        return done;
    }
    let parsed = if p.what == "mesh" {
        serde_json::from_str::<MeshRun>(text.trim()).map(|m| (m.report, m.ready_s))
    } else {
        serde_json::from_str::<ChainReport>(text.trim()).map(|r| (r, None))
    };
    match parsed {
        Ok((r, ready)) => {
            done.report = Some(r);
            done.ready_s = ready;
        }
        Err(e) => done.error = Some(format!("unreadable figures: {e}")),
    }
    done
}

/// The four control processes' CPU per cycle [us] of a mesh run.
fn control_cpu(r: &ChainReport) -> f64 {
    r.processes
        .iter()
        .filter(|p| qolo_msg::node::CONTROL.contains(&p.name.as_str()))
        .map(|p| p.cpu_us_per_cycle)
        .sum()
}

fn find<'a>(runs: &'a [Done], what: &str, rate: f64, ch: usize, fifo: i32) -> Option<&'a Done> {
    runs.iter().find(|d| {
        d.what == what
            && d.rate_hz == rate
            && d.channels == ch
            && d.fifo_priority == fifo
            && d.report.is_some()
    })
}

fn ratio_target(name: &str, ours: f64, theirs: f64, at_most: f64) -> Target {
    let r = ours / theirs;
    Target {
        name: format!("{name} <= {at_most}x"),
        measured: format!("{ours:.0} / {theirs:.0} = {r:.2}x"),
        met: r.is_finite().then_some(r <= at_most),
    }
}

fn rep(d: Option<&Done>) -> Option<&ChainReport> {
    d.and_then(|d| d.report.as_ref())
}

fn targets(a: &BenchArgs, runs: &[Done], fifo: i32) -> Vec<Target> {
    let mut t = Vec::new();
    let rate = a.rate_hz;
    let mesh = find(runs, "mesh", rate, 10, 0);
    // the mesh's own floor: the same four bare processes, iceoryx2 for the data and the
    // mesh's futex words for the wake-up
    let floor = find(runs, "iceoryx2-futex", rate, 10, 0);
    let uds = find(runs, "uds", rate, 10, 0);
    if let (Some(m), Some(b)) = (rep(mesh), rep(floor)) {
        t.push(ratio_target(
            "end-to-end p50, mesh / its floor (three bare hops on futex words) [us]",
            m.end_to_end.p50_us,
            b.end_to_end.p50_us,
            1.2,
        ));
        t.push(ratio_target(
            "end-to-end p99, mesh / its floor [us]",
            m.end_to_end.p99_us,
            b.end_to_end.p99_us,
            1.3,
        ));
        t.push(ratio_target(
            "CPU per cycle, four control processes / the floor's four [us]",
            control_cpu(m),
            b.cpu_us_per_cycle_total,
            1.1,
        ));
    }
    if let (Some(m), Some(u)) = (rep(mesh), rep(uds)) {
        t.push(Target {
            name: "end-to-end p50 at most the Unix-socket peer's".into(),
            measured: format!(
                "p50 {:.0} vs {:.0} us (p99 {:.0} vs {:.0} us)",
                m.end_to_end.p50_us, u.end_to_end.p50_us, m.end_to_end.p99_us, u.end_to_end.p99_us
            ),
            met: Some(m.end_to_end.p50_us <= u.end_to_end.p50_us),
        });
        t.push(Target {
            name: "cheaper in CPU than the Unix-socket peer".into(),
            measured: format!(
                "{:.0} vs {:.0} us per cycle (control processes vs the peer's four)",
                control_cpu(m),
                u.cpu_us_per_cycle_total
            ),
            met: Some(control_cpu(m) < u.cpu_us_per_cycle_total),
        });
    }
    if let Some(m) = rep(find(runs, "mesh", rate, 10, fifo).filter(|_| a.realtime)) {
        t.push(Target {
            name: format!("end-to-end p99.9 below one period with SCHED_FIFO {fifo}"),
            measured: format!(
                "{:.0} us (period {:.0} us)",
                m.end_to_end.p999_us,
                1e6 / rate
            ),
            met: Some(m.end_to_end.p999_us < 1e6 / rate),
        });
    }
    for d in runs
        .iter()
        .filter(|d| d.what == "mesh" && d.rate_hz == rate)
    {
        if let Some(m) = &d.report {
            t.push(Target {
                name: format!(
                    "no CAN gap over two periods (fifo {}, {} s; the issue asks 600 s)",
                    d.fifo_priority, m.duration_s
                ),
                measured: format!(
                    "{} gaps, CAN period jitter p99 {:.0} us, max {:.0} us",
                    m.gaps_over_two_periods, m.output_jitter.p99_us, m.output_jitter.max_us
                ),
                met: Some(m.gaps_over_two_periods == 0),
            });
        }
    }
    if let Some(s) = mesh.and_then(|d| d.ready_s) {
        t.push(Target {
            name: "start-up to ready under 1 s".into(),
            measured: format!("{s:.2} s"),
            met: Some(s < 1.0),
        });
    }
    t
}

fn print_table(runs: &[Done]) {
    say!(
        "{:<15} {:>4} {:>5} {:>3} | {:>6} {:>6} {:>6} {:>6} | {:>6} {:>6} {:>6} | {:>7} {:>5} {:>4} {:>6}",
        "chain",
        "prio",
        "Hz",
        "ch",
        "p50",
        "p99",
        "p99.9",
        "max",
        "hop1",
        "hop2",
        "hop3",
        "cpu/cyc",
        "ctx",
        "gaps",
        "rss"
    );
    say!(
        "{:<15} {:>4} {:>5} {:>3} | {:>27} | {:>20} | {:>7} {:>5} {:>4} {:>6}",
        "",
        "",
        "",
        "",
        "end-to-end [us]",
        "hop p50 [us]",
        "[us]",
        "/cyc",
        "",
        "[MiB]"
    );
    for d in runs {
        match &d.report {
            Some(r) => {
                let hop = |i: usize| r.hops.get(i).map(|h| h.1.p50_us).unwrap_or(f64::NAN);
                let rss: u64 = r.processes.iter().map(|p| p.peak_rss_kib).sum();
                say!(
                    "{:<15} {:>4} {:>5} {:>3} | {:>6.0} {:>6.0} {:>6.0} {:>6.0} | {:>6.0} {:>6.0} {:>6.0} | {:>7.1} {:>5.2} {:>4} {:>6.1}",
                    d.what,
                    d.fifo_priority,
                    d.rate_hz,
                    d.channels,
                    r.end_to_end.p50_us,
                    r.end_to_end.p99_us,
                    r.end_to_end.p999_us,
                    r.end_to_end.max_us,
                    hop(0),
                    hop(1),
                    hop(2),
                    r.cpu_us_per_cycle_total,
                    r.ctx_switches_per_cycle_total,
                    r.gaps_over_two_periods,
                    rss as f64 / 1024.0
                );
                if d.what == "mesh" {
                    let per: Vec<String> = r
                        .processes
                        .iter()
                        .map(|p| format!("{} {:.1}", p.name, p.cpu_us_per_cycle))
                        .collect();
                    say!(
                        "{:<15}      cpu us/cycle: {} (control four {:.1})",
                        "",
                        per.join(", "),
                        control_cpu(r)
                    );
                }
            }
            None => say!(
                "{:<15} {:>4} {:>5} {:>3} | failed: {}",
                d.what,
                d.fifo_priority,
                d.rate_hz,
                d.channels,
                d.error.as_deref().unwrap_or("?")
            ),
        }
    }
}

/// What machine gave the figures.
fn machine() -> serde_json::Value {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find_map(|l| l.strip_prefix("model name"))
                .map(|m| m.trim_start_matches([' ', '\t', ':']).to_string())
        })
        .unwrap_or_default();
    let kernel = nix::sys::utsname::uname()
        .map(|u| u.release().to_string_lossy().into_owned())
        .unwrap_or_default();
    let cpus = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(0);
    serde_json::json!({ "cpu": model, "cpus": cpus, "kernel": kernel })
}

/// `qolo bench`.
pub fn run(a: BenchArgs) -> ExitCode {
    if let Err(e) = check(&a) {
        eprintln!("qolo bench: {e}");
        return ExitCode::from(2);
    }
    let bins = match bin_dir() {
        Ok(b) => b,
        Err(e) => {
            eprintln!("qolo bench: {e}");
            return ExitCode::from(2);
        }
    };
    let fifo = qolo_mesh::load_config(Some(&a.config))
        .ok()
        .and_then(|c| c.realtime.priority_of(qolo_msg::node::MOTOR))
        .unwrap_or(80);
    let plans = plans(&a, fifo);
    let m = machine();
    say!(
        "qolo bench: {} runs of {} s each, one at a time ({} on {} CPUs, kernel {})",
        plans.len(),
        a.duration_s,
        m["cpu"].as_str().unwrap_or("?"),
        m["cpus"],
        m["kernel"].as_str().unwrap_or("?")
    );
    let mut runs = Vec::new();
    for (i, p) in plans.iter().enumerate() {
        say!(
            "qolo bench: run {}/{}: {} at {} Hz, {} channels, SCHED_FIFO {}",
            i + 1,
            plans.len(),
            p.what,
            p.rate_hz,
            p.channels,
            p.fifo
        );
        let d = run_one(&a, p, &bins);
        if let Some(e) = &d.error {
            eprintln!("qolo bench: {}: {e}", p.what);
        }
        runs.push(d);
    }
    say!("");
    print_table(&runs);
    let targets = targets(&a, &runs, fifo);
    say!("\ntargets (ratios of this run's figures):");
    for t in &targets {
        let verdict = match t.met {
            Some(true) => "met",
            Some(false) => "NOT met",
            None => "not measured",
        };
        say!("  [{verdict:>12}] {}: {}", t.name, t.measured);
    }
    if let Some(path) = &a.json {
        let doc = serde_json::json!({ "machine": m, "runs": runs, "targets": targets });
        let text = serde_json::to_string_pretty(&doc).unwrap_or_default();
        if let Err(e) = std::fs::write(path, text) {
            eprintln!("qolo bench: --json {}: {e}", path.display());
            return ExitCode::FAILURE;
        }
        say!("qolo bench: figures written to {}", path.display());
    }
    if runs.iter().any(|d| d.report.is_none()) {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
