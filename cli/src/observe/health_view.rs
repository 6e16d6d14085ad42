//! How `qolo health` shows its report: as text lines, or as a live terminal view (ratatui).

use crate::observe::health::Report;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Paragraph, Row, Table};
use std::io::IsTerminal;
use std::process::ExitCode;
use std::time::Duration;

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map(|v| format!("{v:.digits$}"))
        .unwrap_or_else(|| "-".into())
}

fn names(v: &serde_json::Value) -> String {
    match v.as_array() {
        Some(a) if a.is_empty() => "none".into(),
        Some(a) => a
            .iter()
            .filter_map(|x| x.as_str())
            .collect::<Vec<_>>()
            .join(" "),
        None => v.as_str().unwrap_or("?").to_string(),
    }
}

/// The safety line: state, posture, why motion is withheld, faults.
fn safety_line(r: &Report) -> String {
    match &r.safety {
        None => "safety: no status heard".into(),
        Some(s) => format!(
            "safety: {}  posture {}  inhibit: {}  latched: {}  active: {}",
            names(&s["state"]),
            names(&s["posture"]),
            names(&s["inhibit"]),
            names(&s["latched_faults"]),
            names(&s["active_faults"])
        ),
    }
}

/// The wheels line: speeds, drive states, bus.
fn wheels_line(r: &Report) -> String {
    match &r.wheels {
        None => "wheels: no state heard".into(),
        Some(w) => {
            let wheel = |i: usize| {
                let x = &w["wheel"][i];
                format!(
                    "{:+.3}/{:+.3} m/s {}",
                    x["measured_mps"].as_f64().unwrap_or(f64::NAN),
                    x["commanded_mps"].as_f64().unwrap_or(f64::NAN),
                    names(&x["drive_state"])
                )
            };
            format!(
                "wheels (measured/commanded): left {}  right {}  CAN {} tx errors {} error frames {} rejected {} spoofed {}",
                wheel(0),
                wheel(1),
                names(&w["bus_state"]),
                w["tx_errors"],
                w["bus_errors"],
                w["rx_rejected"],
                w["spoofed"]
            )
        }
    }
}

/// The report as text, for a terminal or a log.
pub fn text(r: &Report) -> Vec<String> {
    let mut out = vec![format!(
        "instance {}: {}",
        r.instance,
        if r.healthy { "healthy" } else { "NOT healthy" }
    )];
    for p in &r.problems {
        out.push(format!("  ! {p}"));
    }
    out.push(format!(
        "{:<8} {:>5} {:>7} {:>3} {:>8} {:>7} {:>7} {:>6} {:>8} {:>8} {:>8}",
        "node",
        "alive",
        "pid",
        "rst",
        "hb age",
        "cyc Hz",
        "misses",
        "lost",
        "lat p50",
        "lat p99",
        "lat max"
    ));
    for n in &r.nodes {
        out.push(format!(
            "{:<8} {:>5} {:>7} {:>3} {:>6}ms {:>7} {:>7} {:>6} {:>6.0}us {:>6.0}us {:>6.0}us",
            n.node,
            if n.alive { "yes" } else { "DEAD" },
            n.pid,
            n.restarts,
            opt(n.heartbeat_age_ms, 0),
            opt(n.cycle_hz, 1),
            n.deadline_misses,
            n.lost_samples,
            n.latency_p50_us,
            n.latency_p99_us,
            n.latency_max_us
        ));
    }
    out.push(format!(
        "{:<24} {:>8} {:>8} {:>9} {:>9} {:>9}",
        "topic", "Hz", "expect", "jit rms", "jit max", "last age"
    ));
    for t in &r.topics {
        out.push(format!(
            "{:<24} {:>8.1} {:>8.0} {:>7.3}ms {:>7.3}ms {:>7}ms{}",
            t.topic,
            t.rate_hz,
            t.expected_hz,
            t.jitter_rms_ms,
            t.jitter_max_ms,
            opt(t.last_age_ms, 1),
            if t.ok { "" } else { "  !" }
        ));
    }
    out.push(safety_line(r));
    out.push(wheels_line(r));
    for c in &r.doctor {
        out.push(format!("doctor: [{}] {}: {}", c.level, c.check, c.detail));
    }
    out
}

/// Listens for one window, ending early when its argument says so, and judges it; `Err(why)`
/// when the view must end (the instance stopped, a signal).
pub type NextReport<'a> = dyn FnMut(&mut dyn FnMut() -> bool) -> Result<Report, String> + 'a;

/// The live view, one window after the other; q, Esc or Ctrl-C quits, and so does a terminal
/// that hangs up. Exit status as for one snapshot, of the last window.
pub fn watch(next: &mut NextReport) -> ExitCode {
    if !std::io::stdout().is_terminal() {
        eprintln!(
            "qolo health --watch: needs a terminal (use --json or the text report in scripts)"
        );
        return ExitCode::from(2);
    }
    let mut terminal = ratatui::init();
    let mut quit = false;
    let mut stop = || {
        // A terminal that hung up ends us too. crossterm's poll spins on such a terminal
        // (stdin at EOF), so ask the kernel first.
        if !quit && stdin_hung_up() {
            quit = true;
        }
        while !quit && event::poll(Duration::ZERO).unwrap_or(true) {
            match event::read() {
                Ok(Event::Key(k)) => {
                    let ctrl_c =
                        k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                    if k.kind == KeyEventKind::Press
                        && (ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc))
                    {
                        quit = true;
                    }
                }
                Ok(_) => {}
                Err(_) => quit = true,
            }
        }
        quit
    };
    let mut healthy = false;
    let mut ended = None;
    loop {
        let report = match next(&mut stop) {
            Ok(r) => r,
            Err(why) => {
                ended = Some(why);
                break;
            }
        };
        if stop() {
            break;
        }
        healthy = report.healthy;
        if terminal.draw(|f| draw(f, &report)).is_err() {
            break;
        }
    }
    ratatui::restore();
    if let Some(why) = ended {
        eprintln!("qolo health: {why}");
        return ExitCode::FAILURE;
    }
    if healthy {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    }
}

/// The terminal on stdin hung up (its window closed, its tmux server killed).
fn stdin_hung_up() -> bool {
    use nix::poll::{poll, PollFd, PollFlags, PollTimeout};
    use std::os::fd::AsFd;
    let stdin = std::io::stdin();
    let mut fds = [PollFd::new(stdin.as_fd(), PollFlags::POLLIN)];
    match poll(&mut fds, PollTimeout::ZERO) {
        Ok(_) => fds[0].revents().is_some_and(|r| {
            r.intersects(PollFlags::POLLHUP | PollFlags::POLLERR | PollFlags::POLLNVAL)
        }),
        Err(_) => true,
    }
}

/// A problem, a dead node, a topic not ok, a failed check.
fn bad() -> Style {
    Style::default().fg(Color::Red).add_modifier(Modifier::BOLD)
}
/// Healthy, no problem.
fn good() -> Style {
    Style::default().fg(Color::Green)
}
/// The title and the tables' headers.
fn head() -> Style {
    Style::default().add_modifier(Modifier::BOLD)
}

/// One window's report: title, problems, nodes, topics, the device, the doctor, top down.
fn draw(f: &mut ratatui::Frame, r: &Report) {
    let [title, problems, nodes, topics, state, doctor] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length((r.problems.len().clamp(1, 6) + 2) as u16),
        Constraint::Length((r.nodes.len() + 3) as u16),
        Constraint::Length((r.topics.len() + 3) as u16),
        Constraint::Length(4),
        Constraint::Min(3),
    ])
    .areas(f.area());
    f.render_widget(title_line(r), title);
    f.render_widget(problems_list(r), problems);
    f.render_widget(nodes_table(r), nodes);
    f.render_widget(topics_table(r), topics);
    f.render_widget(
        Paragraph::new(vec![Line::raw(safety_line(r)), Line::raw(wheels_line(r))])
            .block(Block::bordered().title("device")),
        state,
    );
    f.render_widget(doctor_list(r), doctor);
}

/// The instance and the verdict.
fn title_line(r: &Report) -> Paragraph<'static> {
    Paragraph::new(Line::from(vec![
        Span::styled(format!("qolo health  instance {}  ", r.instance), head()),
        if r.healthy {
            Span::styled("HEALTHY", good())
        } else {
            Span::styled("NOT HEALTHY", bad())
        },
        Span::raw("   (q quits)"),
    ]))
}

/// One line a problem, or "none".
fn problems_list(r: &Report) -> Paragraph<'static> {
    let lines: Vec<Line> = if r.problems.is_empty() {
        vec![Line::styled("none", good())]
    } else {
        r.problems
            .iter()
            .map(|p| Line::styled(p.clone(), bad()))
            .collect()
    };
    Paragraph::new(lines).block(Block::bordered().title("problems"))
}

/// One row a node, a dead one in red.
fn nodes_table(r: &Report) -> Table<'static> {
    let rows = r.nodes.iter().map(|n| {
        Row::new(vec![
            n.node.clone(),
            if n.alive {
                "alive".into()
            } else {
                "DEAD".into()
            },
            n.pid.to_string(),
            n.restarts.to_string(),
            n.state.clone(),
            format!("{} ms", opt(n.heartbeat_age_ms, 0)),
            opt(n.cycle_hz, 1),
            n.deadline_misses.to_string(),
            format!("{:.0}/{:.0} us", n.cycle_mean_us, n.cycle_max_us),
            format!(
                "{:.0}/{:.0}/{:.0} us",
                n.latency_p50_us, n.latency_p99_us, n.latency_max_us
            ),
            n.lost_samples.to_string(),
        ])
        .style(if n.alive { Style::default() } else { bad() })
    });
    Table::new(
        rows,
        [
            Constraint::Length(8),
            Constraint::Length(6),
            Constraint::Length(8),
            Constraint::Length(4),
            Constraint::Length(12),
            Constraint::Length(8),
            Constraint::Length(7),
            Constraint::Length(7),
            Constraint::Length(16),
            Constraint::Length(22),
            Constraint::Length(6),
        ],
    )
    .header(
        Row::new(vec![
            "node",
            "state",
            "pid",
            "rst",
            "heartbeat",
            "age",
            "cyc Hz",
            "misses",
            "cycle mean/max",
            "latency p50/p99/max",
            "lost",
        ])
        .style(head()),
    )
    .block(Block::bordered().title("nodes"))
}

/// One row a topic, one not ok in red.
fn topics_table(r: &Report) -> Table<'static> {
    let rows = r.topics.iter().map(|t| {
        Row::new(vec![
            t.topic.to_string(),
            format!("{:.1}", t.rate_hz),
            format!("{:.0}", t.expected_hz),
            format!("{:.3} ms", t.jitter_rms_ms),
            format!("{:.3} ms", t.jitter_max_ms),
            format!("{} ms", opt(t.last_age_ms, 1)),
        ])
        .style(if t.ok { Style::default() } else { bad() })
    });
    Table::new(
        rows,
        [
            Constraint::Length(24),
            Constraint::Length(8),
            Constraint::Length(7),
            Constraint::Length(11),
            Constraint::Length(11),
            Constraint::Length(10),
        ],
    )
    .header(
        Row::new(vec![
            "topic",
            "Hz",
            "expect",
            "jitter rms",
            "jitter max",
            "last age",
        ])
        .style(head()),
    )
    .block(Block::bordered().title("topics"))
}

/// One line a check of the doctor, coloured by its level.
fn doctor_list(r: &Report) -> Paragraph<'static> {
    let lines: Vec<Line> = r
        .doctor
        .iter()
        .map(|c| {
            let style = match c.level {
                "fail" => bad(),
                "warn" => Style::default().fg(Color::Yellow),
                _ => Style::default(),
            };
            Line::styled(format!("[{}] {}: {}", c.level, c.check, c.detail), style)
        })
        .collect();
    Paragraph::new(lines).block(Block::bordered().title("doctor"))
}
