//! `qolo plot FILE`: a run as one picture (SVG): posture and switches, the torso pressure map,
//! intent, commanded and measured wheel speeds, the safety state and faults, and the base's
//! path.

use crate::observe::replay::{self, Recording};
use plotters::coord::Shift;
use plotters::prelude::*;
use qolo_msg::*;
use std::path::PathBuf;
use std::process::ExitCode;

/// Options of `qolo plot`.
#[derive(Debug, Clone, clap::Args)]
pub struct PlotArgs {
    /// The recording (an MCAP file written by qolo-logger).
    pub file: PathBuf,
    /// Where to write the picture (SVG; default: FILE with .svg).
    #[arg(long, short)]
    pub out: Option<PathBuf>,
}

type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;
type PlotResult = Result<(), String>;

fn e(x: impl std::fmt::Display) -> String {
    x.to_string()
}

/// Seconds since the run's first sample.
struct Clock(u64);
impl Clock {
    fn s(&self, stamp_ns: u64) -> f64 {
        stamp_ns.saturating_sub(self.0) as f64 / 1e9
    }
}

const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

/// One panel of lines over time.
fn lines(
    area: &Area,
    title: &str,
    y_desc: &str,
    t_max: f64,
    series: &[(&str, Vec<(f64, f64)>)],
) -> PlotResult {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for (_, s) in series {
        for (_, y) in s {
            if y.is_finite() {
                lo = lo.min(*y);
                hi = hi.max(*y);
            }
        }
    }
    if !lo.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.1).max(0.05);
    let mut c = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))
        .map_err(e)?;
    c.configure_mesh()
        .x_desc("t [s]")
        .y_desc(y_desc)
        .max_light_lines(2)
        .draw()
        .map_err(e)?;
    for (k, (name, s)) in series.iter().enumerate() {
        let color = COLORS[k % COLORS.len()];
        c.draw_series(LineSeries::new(s.iter().copied(), color.stroke_width(2)))
            .map_err(e)?
            .label(*name)
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
    }
    c.configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK.mix(0.3))
        .draw()
        .map_err(e)?;
    Ok(())
}

/// Keeps at most `n` points of a series (every k-th), so that a long run stays a small file.
fn thin(v: Vec<(f64, f64)>, n: usize) -> Vec<(f64, f64)> {
    let k = (v.len() / n.max(1)).max(1);
    v.into_iter().step_by(k).collect()
}

fn pressure_map(area: &Area, rec: &Recording, clock: &Clock, t_max: f64) -> PlotResult {
    let mut c = ChartBuilder::on(area)
        .caption(
            "torso pressure per channel (white 0, dark red full scale)",
            ("sans-serif", 18),
        )
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..t_max, 0.0..CHANNELS as f64)
        .map_err(e)?;
    c.configure_mesh()
        .x_desc("t [s]")
        .y_desc("channel")
        .y_labels(CHANNELS + 1)
        .y_label_formatter(&|y| format!("{:.0}", y))
        .disable_mesh()
        .draw()
        .map_err(e)?;
    let full = rec
        .torso
        .iter()
        .flat_map(|t| t.pressure.iter().copied())
        .filter(|p| p.is_finite())
        .fold(1.0f64, f64::max);
    // 300 time bins: the mean pressure of each channel in each
    let bins = 300usize;
    let mut sum = vec![[0.0f64; CHANNELS]; bins];
    let mut n = vec![0u32; bins];
    for t in &rec.torso {
        let b = ((clock.s(t.header.stamp_ns) / t_max) * bins as f64) as usize;
        if let (Some(s), Some(k)) = (sum.get_mut(b), n.get_mut(b)) {
            for (acc, p) in s.iter_mut().zip(t.pressure.iter()) {
                *acc += if p.is_finite() { *p } else { 0.0 };
            }
            *k += 1;
        }
    }
    let dt = t_max / bins as f64;
    let mut cells = Vec::new();
    for (b, (s, k)) in sum.iter().zip(n.iter()).enumerate() {
        if *k == 0 {
            continue;
        }
        for (ch, acc) in s.iter().enumerate() {
            let x = (acc / *k as f64 / full).clamp(0.0, 1.0);
            let color = RGBColor(255, (255.0 * (1.0 - x)) as u8, (255.0 * (1.0 - x)) as u8);
            let color = if x > 0.5 {
                RGBColor((255.0 * (1.5 - x)) as u8, 0, 0)
            } else {
                color
            };
            let t0 = b as f64 * dt;
            cells.push(Rectangle::new(
                [(t0, ch as f64), (t0 + dt, ch as f64 + 1.0)],
                color.filled(),
            ));
        }
    }
    c.draw_series(cells).map_err(e)?;
    Ok(())
}

fn path(area: &Area, rec: &Recording) -> PlotResult {
    let pts: Vec<(f64, f64)> = rec.truth.iter().map(|t| (t.x_m, t.y_m)).collect();
    let (title, pts) = if pts.is_empty() {
        // no plant: the path the wheels measured, integrated
        let mut out = Vec::new();
        let (mut x, mut y, mut th, mut last) = (0.0f64, 0.0f64, 0.0f64, None::<u64>);
        for w in &rec.wheels {
            if let Some(l) = last {
                let dt = w.header.stamp_ns.saturating_sub(l) as f64 / 1e9;
                x += w.measured_v_mps * th.cos() * dt;
                y += w.measured_v_mps * th.sin() * dt;
                th += w.measured_omega_radps * dt;
            }
            last = Some(w.header.stamp_ns);
            out.push((x, y));
        }
        ("base path from the measured wheel speeds [m]", out)
    } else {
        ("base path (the plant's ground truth) [m]", pts)
    };
    let (mut x0, mut x1, mut y0, mut y1) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for (x, y) in &pts {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    // equal scales on both axes: the path's true shape
    let half = ((x1 - x0).max(y1 - y0) / 2.0 + 0.2).max(0.5);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let mut c = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(50)
        .build_cartesian_2d((cx - half)..(cx + half), (cy - half)..(cy + half))
        .map_err(e)?;
    c.configure_mesh()
        .x_desc("x [m]")
        .y_desc("y [m]")
        .draw()
        .map_err(e)?;
    c.draw_series(LineSeries::new(
        thin(pts.clone(), 2000),
        COLORS[0].stroke_width(2),
    ))
    .map_err(e)?;
    if let (Some(a), Some(b)) = (pts.first(), pts.last()) {
        c.draw_series([
            Circle::new(*a, 6, COLORS[2].filled()),
            Circle::new(*b, 6, COLORS[1].filled()),
        ])
        .map_err(e)?;
    }
    Ok(())
}

/// Faults as they latch or start: (time, name).
fn fault_onsets(rec: &Recording, clock: &Clock) -> Vec<(f64, String)> {
    let mut out = Vec::new();
    let mut before = 0u32;
    for s in &rec.status {
        let now = s.active_faults | s.latched_faults;
        let new = now & !before;
        for n in names_of(new, &fault::NAMES) {
            out.push((clock.s(s.header.stamp_ns), n.to_string()));
        }
        before = now;
    }
    out
}

/// Points kept of each series over time.
const POINTS: usize = 3000;

/// The run's time axis: its clock (from the first torso sample, else the first status) and
/// its length [s], at least 1 s.
fn time_axis(rec: &Recording) -> (Clock, f64) {
    let t0 = rec
        .torso
        .first()
        .map(|t| t.header.stamp_ns)
        .or_else(|| rec.status.first().map(|s| s.header.stamp_ns))
        .unwrap_or(0);
    let clock = Clock(t0);
    let t_max = [
        rec.torso.last().map(|t| t.header.stamp_ns),
        rec.status.last().map(|t| t.header.stamp_ns),
        rec.wheels.last().map(|t| t.header.stamp_ns),
    ]
    .into_iter()
    .flatten()
    .map(|s| clock.s(s))
    .fold(1.0f64, f64::max);
    (clock, t_max)
}

/// The title, five panels over time, and below them the path beside the summary.
fn draw(root: &Area, rec: &Recording, name: &str) -> PlotResult {
    root.fill(&WHITE).map_err(e)?;
    let (clock, t_max) = time_axis(rec);
    let (title, body) = root.split_vertically(36);
    title
        .draw_text(
            &format!("qolo run {name}: {t_max:.1} s"),
            &("sans-serif", 24).into_font().color(&BLACK),
            (12, 6),
        )
        .map_err(e)?;
    let (series, bottom) = body.split_vertically(body.dim_in_pixel().1 as i32 - 420);
    let panels = series.split_evenly((5, 1));
    let [posture, pressure, intent, wheels, safety] = panels.as_slice() else {
        return Err("layout".into());
    };
    posture_panel(posture, rec, &clock, t_max)?;
    pressure_map(pressure, rec, &clock, t_max)?;
    intent_panel(intent, rec, &clock, t_max)?;
    wheels_panel(wheels, rec, &clock, t_max)?;
    let onsets = fault_onsets(rec, &clock);
    safety_panel(safety, rec, &clock, t_max)?;
    fault_labels(safety, t_max, &onsets)?;
    let (left, right) = bottom.split_horizontally(440);
    path(&left, rec)?;
    let lines_of_text = summary(rec, &clock, &onsets);
    for (k, l) in lines_of_text.iter().enumerate() {
        right
            .draw_text(
                l,
                &("sans-serif", 16).into_font().color(&BLACK),
                (20, 30 + 22 * k as i32),
            )
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}

/// The posture, and the four switches stacked above it (each high when on).
fn posture_panel(area: &Area, rec: &Recording, clock: &Clock, t_max: f64) -> PlotResult {
    let sw = |f: fn(&Switches) -> bool, offset: f64| {
        thin(
            rec.switches
                .iter()
                .map(|s| {
                    (
                        clock.s(s.header.stamp_ns),
                        offset + if f(s) { 0.8 } else { 0.0 },
                    )
                })
                .collect(),
            POINTS,
        )
    };
    lines(
        area,
        "posture (0 unknown 1 seated 2 standing up 3 standing 4 sitting down) and switches (high = on)",
        "",
        t_max,
        &[
            (
                "posture",
                thin(
                    rec.status
                        .iter()
                        .map(|s| (clock.s(s.header.stamp_ns), s.posture as f64))
                        .collect(),
                    POINTS,
                ),
            ),
            ("lever locked", sw(|s| s.lever_locked, 5.0)),
            ("standing switch", sw(|s| s.standing, 6.0)),
            ("sitting switch", sw(|s| s.sitting, 7.0)),
            ("brake engaged", sw(|s| s.brake_engaged, 8.0)),
        ],
    )
}

/// The intent's speed and turn rate.
fn intent_panel(area: &Area, rec: &Recording, clock: &Clock, t_max: f64) -> PlotResult {
    lines(
        area,
        "intent",
        "",
        t_max,
        &[
            (
                "v [m/s]",
                thin(
                    rec.intent
                        .iter()
                        .map(|i| (clock.s(i.header.stamp_ns), i.v_mps))
                        .collect(),
                    POINTS,
                ),
            ),
            (
                "omega [rad/s]",
                thin(
                    rec.intent
                        .iter()
                        .map(|i| (clock.s(i.header.stamp_ns), i.omega_radps))
                        .collect(),
                    POINTS,
                ),
            ),
        ],
    )
}

/// Each wheel's commanded and measured ground speed.
fn wheels_panel(area: &Area, rec: &Recording, clock: &Clock, t_max: f64) -> PlotResult {
    let wheel = |side: usize, measured: bool| {
        thin(
            rec.wheels
                .iter()
                .filter_map(|w| {
                    let x = w.wheel.get(side)?;
                    Some((
                        clock.s(w.header.stamp_ns),
                        if measured {
                            x.measured_mps
                        } else {
                            x.commanded_mps
                        },
                    ))
                })
                .collect(),
            POINTS,
        )
    };
    lines(
        area,
        "wheel ground speeds",
        "[m/s]",
        t_max,
        &[
            ("left commanded", wheel(LEFT, false)),
            ("left measured", wheel(LEFT, true)),
            ("right commanded", wheel(RIGHT, false)),
            ("right measured", wheel(RIGHT, true)),
        ],
    )
}

/// The safety state, the supervisor's drive mode, and how many faults are active or latched.
fn safety_panel(area: &Area, rec: &Recording, clock: &Clock, t_max: f64) -> PlotResult {
    let status_stamps: std::collections::HashSet<u64> =
        rec.status.iter().map(|s| s.header.stamp_ns).collect();
    lines(
        area,
        "safety state (0 inhibited 1 arming 2 armed 3 stopping), drive mode (0 disabled 1 drive 2 controlled stop 3 quick stop), faults as they start",
        "",
        t_max,
        &[
            (
                "state",
                thin(
                    rec.status
                        .iter()
                        .map(|s| (clock.s(s.header.stamp_ns), s.state as f64))
                        .collect(),
                    POINTS,
                ),
            ),
            (
                "drive mode",
                thin(
                    rec.drive
                        .iter()
                        // the supervisor's commands only: each has its status, of the same
                        // stamp (a rogue's have none)
                        .filter(|d| status_stamps.contains(&d.header.stamp_ns))
                        .map(|d| (clock.s(d.header.stamp_ns), d.mode as f64 + 0.05))
                        .collect(),
                    POINTS,
                ),
            ),
            (
                "faults active or latched",
                thin(
                    rec.status
                        .iter()
                        .map(|s| {
                            (
                                clock.s(s.header.stamp_ns),
                                (s.active_faults | s.latched_faults).count_ones() as f64,
                            )
                        })
                        .collect(),
                    POINTS,
                ),
            ),
        ],
    )
}

/// The fault names where they start, along the safety panel's top (the first 12).
fn fault_labels(safety: &Area, t_max: f64, onsets: &[(f64, String)]) -> PlotResult {
    let (w, _) = safety.dim_in_pixel();
    let plot_w = w as f64 - 60.0 - 16.0;
    for (k, (t, name)) in onsets.iter().take(12).enumerate() {
        let x = 60 + 8 + (t / t_max * plot_w) as i32;
        safety
            .draw_text(
                &format!("| {name} at {t:.2} s"),
                &("sans-serif", 14).into_font().color(&RED),
                (x, 40 + 16 * k as i32),
            )
            .map_err(e)?;
    }
    Ok(())
}

/// What the picture cannot show at a glance, as text beside the path.
fn summary(rec: &Recording, clock: &Clock, onsets: &[(f64, String)]) -> Vec<String> {
    let mut out = vec![format!(
        "{} messages; {} torso samples, {} safety cycles{}",
        rec.messages,
        rec.torso.len(),
        rec.status.len(),
        rec.cut
            .as_ref()
            .map(|c| format!("; the file ends early ({c})"))
            .unwrap_or_default()
    )];
    if let Some(t) = rec.truth.last() {
        out.push(format!(
            "odometer {:.2} m, heading {:.0} deg, final posture {}",
            t.odometer_m,
            t.theta_rad.to_degrees(),
            Posture::from_u8(t.posture).name()
        ));
    }
    let v_max = rec
        .wheels
        .iter()
        .map(|w| w.measured_v_mps.abs())
        .fold(0.0, f64::max);
    out.push(format!("top measured speed {v_max:.2} m/s"));
    if onsets.is_empty() {
        out.push("no fault".into());
    }
    for (t, n) in onsets.iter().take(10) {
        out.push(format!("fault {n} at {t:.2} s"));
    }
    if let Some(s) = rec.status.last() {
        out.push(format!(
            "at the end ({:.1} s): {}, inhibit: {}",
            clock.s(s.header.stamp_ns),
            SafetyState::from_u8(s.state)
                .and_then(|x| SafetyState::NAMES.get(x as usize))
                .unwrap_or(&"?"),
            names_of(s.inhibit, &inhibit::NAMES)
                .collect::<Vec<_>>()
                .join(" ")
        ));
    }
    out
}

pub fn run(args: PlotArgs) -> ExitCode {
    let rec = match replay::read(&args.file) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("qolo plot: {e}");
            return ExitCode::from(2);
        }
    };
    if rec.torso.is_empty() && rec.status.is_empty() {
        eprintln!(
            "qolo plot: {}: no torso samples and no safety status: nothing to draw",
            args.file.display()
        );
        return ExitCode::from(2);
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.file.with_extension("svg"));
    let name = args
        .file
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let result = {
        let root = SVGBackend::new(&out, (1400, 2000)).into_drawing_area();
        draw(&root, &rec, &name)
    };
    match result {
        Ok(()) => {
            say!("qolo plot: {}", out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("qolo plot: drawing {}: {e}", out.display());
            ExitCode::FAILURE
        }
    }
}
