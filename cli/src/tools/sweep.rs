//! `qolo sweep`: the paper's usability question on the plant's mechanics. For a grid of user
//! masses and heights, with 2 and with 3 gas springs, can the user stand up and sit down?
//! Then 200 users drawn from the study's distributions: their transition times and lean
//! angles beside the paper's. Prints tables and draws one picture (SVG).

use plotters::prelude::*;
use qolo_sim::population::UserTraits;
use qolo_sim::study::{self, Spread};
use qolo_sim::sweep::{attempt, population, stats, steps, Attempt};
use std::path::PathBuf;
use std::process::ExitCode;

/// Options of `qolo sweep`.
#[derive(Debug, Clone, clap::Args)]
pub struct SweepArgs {
    /// Lightest user of the grid [kg].
    #[arg(long, default_value_t = 45.0)]
    pub mass_min_kg: f64,
    /// Heaviest user of the grid [kg].
    #[arg(long, default_value_t = 100.0)]
    pub mass_max_kg: f64,
    /// Mass step of the grid [kg].
    #[arg(long, default_value_t = 2.5)]
    pub mass_step_kg: f64,
    /// Shortest user of the grid [m].
    #[arg(long, default_value_t = 1.50)]
    pub height_min_m: f64,
    /// Tallest user of the grid [m].
    #[arg(long, default_value_t = 1.90)]
    pub height_max_m: f64,
    /// Height step of the grid [m].
    #[arg(long, default_value_t = 0.05)]
    pub height_step_m: f64,
    /// Users drawn from the study's distributions for the transition statistics (0: none).
    #[arg(long, default_value_t = 200)]
    pub users: usize,
    /// The drawn users are seeds SEED+1 .. SEED+USERS (seed 0, the paper's mean user, is
    /// never drawn). At most 1e12.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where to draw the picture (SVG).
    #[arg(long, short, default_value = "sweep.svg")]
    pub out: PathBuf,
    /// Also write every attempt as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// One grid cell's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cell {
    /// Stands up and sits down.
    Both,
    /// Stands up, cannot sit down (the springs win: too light for them).
    StandsOnly,
    /// Cannot stand up (the load wins: too heavy for them).
    Neither,
}

impl Cell {
    fn of(a: &Attempt) -> Cell {
        match (a.stood, a.sat) {
            (true, true) => Cell::Both,
            (true, false) => Cell::StandsOnly,
            _ => Cell::Neither,
        }
    }
    fn glyph(self) -> char {
        match self {
            Cell::Both => '#',
            Cell::StandsOnly => 'u',
            Cell::Neither => '.',
        }
    }
    fn color(self) -> RGBColor {
        match self {
            Cell::Both => RGBColor(44, 160, 44),
            Cell::StandsOnly => RGBColor(255, 187, 120),
            Cell::Neither => RGBColor(214, 39, 40),
        }
    }
}

fn check(args: &SweepArgs) -> Result<(), String> {
    let grid = [
        ("--mass-min-kg", args.mass_min_kg, 20.0, 200.0),
        ("--mass-max-kg", args.mass_max_kg, 20.0, 200.0),
        ("--mass-step-kg", args.mass_step_kg, 0.1, 50.0),
        ("--height-min-m", args.height_min_m, 1.0, 2.3),
        ("--height-max-m", args.height_max_m, 1.0, 2.3),
        ("--height-step-m", args.height_step_m, 0.005, 0.5),
    ];
    for (name, v, lo, hi) in grid {
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return Err(format!("{name} {v}: must be within [{lo}, {hi}]"));
        }
    }
    if args.mass_min_kg > args.mass_max_kg {
        return Err("--mass-min-kg must not exceed --mass-max-kg".into());
    }
    if args.height_min_m > args.height_max_m {
        return Err("--height-min-m must not exceed --height-max-m".into());
    }
    // about 0.1 s an attempt in a debug build: keep a sweep to minutes
    if args.users > 2_000 {
        return Err(format!("--users {}: at most 2000", args.users));
    }
    if args.seed > 1_000_000_000_000 {
        return Err(format!("--seed {}: at most 1e12", args.seed));
    }
    let cells = ((args.mass_max_kg - args.mass_min_kg) / args.mass_step_kg + 1.0)
        * ((args.height_max_m - args.height_min_m) / args.height_step_m + 1.0);
    if cells > 2_500.0 {
        return Err(format!(
            "{cells:.0} grid cells (masses x heights): at most 2500, take larger steps"
        ));
    }
    Ok(())
}

/// Mean and standard deviation of the finite values (None for fewer than two).
fn spread(v: &[f64]) -> Option<Spread> {
    let s = stats(v.iter().copied().filter(|x| x.is_finite()));
    (s.n >= 2).then_some(Spread {
        mean: s.mean,
        sd: s.sd,
    })
}

/// The command.
pub fn run(args: SweepArgs) -> ExitCode {
    if let Err(e) = check(&args) {
        eprintln!("qolo sweep: {e}");
        return ExitCode::from(2);
    }
    let masses = steps(args.mass_min_kg, args.mass_max_kg, args.mass_step_kg);
    let heights = steps(args.height_min_m, args.height_max_m, args.height_step_m);
    let grid = attempt_grid(&masses, &heights);
    print_grids(&masses, &heights, &grid);
    print_windows(&heights, &grid);
    let drawn = drawn_users(&args);
    if !drawn.is_empty() {
        print_drawn(&drawn);
    }
    if let Some(path) = &args.json {
        if let Err(e) = write_json(path, &grid) {
            eprintln!("qolo sweep: {}: {e}", path.display());
            return ExitCode::from(2);
        }
    }
    match draw(&args, &masses, &heights, &grid, &drawn) {
        Ok(()) => {
            println!("picture: {}", args.out.display());
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("qolo sweep: {}: {e}", args.out.display());
            ExitCode::from(2)
        }
    }
}

/// Every user of the grid tries, with 2 and with 3 springs; in the grid's order: spring set,
/// then height, then mass. The progress goes to stderr, once a height.
fn attempt_grid(masses: &[f64], heights: &[f64]) -> Vec<(u8, f64, f64, Attempt)> {
    let total = masses.len() * heights.len() * 2;
    eprintln!(
        "qolo sweep: {total} sit-to-stand and stand-to-sit attempts ({} masses x {} heights x 2 spring sets)",
        masses.len(),
        heights.len()
    );
    let mut grid: Vec<(u8, f64, f64, Attempt)> = Vec::with_capacity(total);
    for springs in [2u8, 3] {
        for &h in heights {
            for &m in masses {
                grid.push((springs, m, h, attempt(m, h, springs)));
            }
            eprint!("\r  {} of {total}", grid.len());
        }
    }
    eprintln!();
    grid
}

/// The grid as a table of glyphs per spring set, masses down and heights across.
fn print_grids(masses: &[f64], heights: &[f64], grid: &Grid) {
    // the grid's order: spring set, then height, then mass
    let cell = |springs: u8, mi: usize, hi: usize| {
        (usize::from(springs) - 2) * heights.len() * masses.len() + hi * masses.len() + mi
    };
    for springs in [2u8, 3] {
        println!("\n{springs} springs: '#' stands up and sits down, 'u' stands up but cannot sit down, '.' cannot stand up");
        print!("{:>8}", "kg \\ m");
        for h in heights {
            print!(" {h:>4.2}");
        }
        println!();
        for (mi, &m) in masses.iter().enumerate() {
            print!("{m:>8.1}");
            for (hi, _) in heights.iter().enumerate() {
                let c = grid
                    .get(cell(springs, mi, hi))
                    .map(|(_, _, _, a)| Cell::of(a).glyph())
                    .unwrap_or('?');
                print!("    {c}");
            }
            println!();
        }
    }
}

/// The window of masses that stand up and sit down, at the height nearest the study's mean,
/// beside the paper's.
fn print_windows(heights: &[f64], grid: &Grid) {
    let mean_h = heights
        .iter()
        .copied()
        .min_by(|a, b| {
            (a - study::HEIGHT_M.mean)
                .abs()
                .total_cmp(&(b - study::HEIGHT_M.mean).abs())
        })
        .unwrap_or(study::HEIGHT_M.mean);
    println!();
    for (springs, paper) in [(2u8, study::TWO_SPRINGS_KG), (3, study::THREE_SPRINGS_KG)] {
        let ok: Vec<f64> = grid
            .iter()
            .filter(|(s, _, h, a)| *s == springs && *h == mean_h && Cell::of(a) == Cell::Both)
            .map(|(_, m, _, _)| *m)
            .collect();
        let window = ok.first().zip(ok.last()).map(|(a, b)| (*a, *b));
        match window {
            Some((lo, hi)) => println!(
                "{springs} springs at {mean_h:.2} m: users of {lo:.1} to {hi:.1} kg stand up and sit down (paper: about {} to {} kg)",
                paper.0, paper.1
            ),
            None => println!(
                "{springs} springs at {mean_h:.2} m: no user of the grid stands up and sits down (paper: about {} to {} kg)",
                paper.0, paper.1
            ),
        }
    }
}

/// The users drawn from the study's distributions, each with their attempt (none for
/// `--users 0`).
fn drawn_users(args: &SweepArgs) -> Vec<(UserTraits, Attempt)> {
    if args.users > 0 {
        eprintln!(
            "qolo sweep: {} users drawn from the study's distributions (seeds {}..={})",
            args.users,
            args.seed + 1,
            args.seed + args.users as u64
        );
        population(args.users, args.seed)
    } else {
        Vec::new()
    }
}

/// The drawn users' transition times and lean angles beside the paper's, then the first of
/// them who could not complete both transitions.
fn print_drawn(drawn: &[(UserTraits, Attempt)]) {
    let rise: Vec<f64> = drawn.iter().filter_map(|(_, a)| a.rise_s).collect();
    let sit: Vec<f64> = drawn.iter().filter_map(|(_, a)| a.sit_s).collect();
    // the lean measured when the knee started to move, as the study's markers did
    let gamma: Vec<f64> = drawn.iter().filter_map(|(_, a)| a.rise_lean_deg).collect();
    let beta: Vec<f64> = drawn.iter().filter_map(|(_, a)| a.sit_lean_deg).collect();
    let stood = drawn.iter().filter(|(_, a)| a.stood).count();
    let sat = drawn.iter().filter(|(_, a)| a.sat).count();
    println!(
        "\n{} drawn users: {stood} stood up, {sat} sat down again",
        drawn.len()
    );
    println!("{:<26} {:>16} {:>16}", "", "this plant", "paper (mean, sd)");
    for (name, v, paper) in [
        ("sit-to-stand time [s]", &rise, study::RISE_S),
        ("stand-to-sit time [s]", &sit, study::SIT_S),
        ("lean to rise, gamma [deg]", &gamma, study::GAMMA_DEG),
        ("lean to sit, beta [deg]", &beta, study::BETA_DEG),
    ] {
        let got = spread(v)
            .map(|s| format!("{:.2} +/- {:.2}", s.mean, s.sd))
            .unwrap_or_else(|| "-".into());
        println!(
            "{name:<26} {got:>16} {:>16}",
            format!("{} +/- {}", paper.mean, paper.sd)
        );
    }
    let failed: Vec<String> = drawn
        .iter()
        .filter(|(_, a)| !(a.stood && a.sat))
        .take(10)
        .map(|(u, a)| {
            format!(
                "  {:.1} kg, {:.2} m, {} springs: {}",
                u.mass_kg,
                u.height_m,
                u.springs,
                a.why.unwrap_or("did not finish")
            )
        })
        .collect();
    if !failed.is_empty() {
        println!("users who could not complete both transitions (first 10):");
        for f in failed {
            println!("{f}");
        }
    }
}

/// Every attempt of the grid as JSON.
fn write_json(path: &std::path::Path, grid: &Grid) -> std::io::Result<()> {
    let rows: Vec<serde_json::Value> = grid
        .iter()
        .map(|(s, m, h, a)| {
            serde_json::json!({
                "springs": s, "mass_kg": m, "height_m": h, "stood": a.stood,
                "sat": a.sat, "rise_s": a.rise_s, "sit_s": a.sit_s, "why": a.why,
            })
        })
        .collect();
    let text = serde_json::json!({ "grid": rows }).to_string();
    std::fs::write(path, text)
}

type Grid = [(u8, f64, f64, Attempt)];

/// The grid's extent in the picture: each cell centred on its mass and height.
struct Extent {
    half_m: f64,
    half_h: f64,
    m: std::ops::Range<f64>,
    h: std::ops::Range<f64>,
}

/// The picture: each spring set's grid above, the drawn users' transition times below.
fn draw(
    args: &SweepArgs,
    masses: &[f64],
    heights: &[f64],
    grid: &Grid,
    drawn: &[(UserTraits, Attempt)],
) -> Result<(), String> {
    let e = |x: &dyn std::fmt::Display| x.to_string();
    let root = SVGBackend::new(&args.out, (1200, 900)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (top, bottom) = root.split_vertically(560);
    let panels = top.split_evenly((1, 2));
    let half_m = args.mass_step_kg / 2.0;
    let half_h = args.height_step_m / 2.0;
    let extent = Extent {
        half_m,
        half_h,
        m: masses.first().copied().unwrap_or(45.0) - half_m
            ..masses.last().copied().unwrap_or(100.0) + half_m,
        h: heights.first().copied().unwrap_or(1.5) - half_h
            ..heights.last().copied().unwrap_or(1.9) + half_h,
    };
    for (panel, (springs, paper)) in panels
        .iter()
        .zip([(2u8, study::TWO_SPRINGS_KG), (3, study::THREE_SPRINGS_KG)])
    {
        grid_panel(panel, &extent, grid, springs, paper)?;
    }
    // Below: the drawn users' transition times beside the paper's mean and spread.
    let halves = bottom.split_evenly((1, 2));
    for (area, (title, times, paper)) in halves.iter().zip([
        (
            "sit-to-stand time of the drawn users [s]; paper mean +/- sd dashed",
            drawn
                .iter()
                .filter_map(|(_, a)| a.rise_s)
                .collect::<Vec<f64>>(),
            study::RISE_S,
        ),
        (
            "stand-to-sit time of the drawn users [s]; paper mean +/- sd dashed",
            drawn.iter().filter_map(|(_, a)| a.sit_s).collect(),
            study::SIT_S,
        ),
    ]) {
        times_panel(area, title, &times, paper)?;
    }
    root.present().map_err(|x| e(&x))?;
    Ok(())
}

type SweepArea<'a> = DrawingArea<SVGBackend<'a>, plotters::coord::Shift>;

/// One spring set's grid, a coloured cell a user, and the paper's window as a box.
fn grid_panel(
    panel: &SweepArea,
    extent: &Extent,
    grid: &Grid,
    springs: u8,
    paper: (f64, f64),
) -> Result<(), String> {
    let e = |x: &dyn std::fmt::Display| x.to_string();
    let (half_m, half_h) = (extent.half_m, extent.half_h);
    let mut chart = ChartBuilder::on(panel)
        .caption(
            format!("{springs} gas springs: green stands up and sits down, orange cannot sit down, red cannot stand up; box: paper"),
            ("sans-serif", 13),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(extent.m.clone(), extent.h.clone())
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("user mass [kg]")
        .y_desc("user height [m]")
        .draw()
        .map_err(|x| e(&x))?;
    chart
        .draw_series(
            grid.iter()
                .filter(|(s, ..)| *s == springs)
                .map(|(_, m, h, a)| {
                    Rectangle::new(
                        [(m - half_m, h - half_h), (m + half_m, h + half_h)],
                        Cell::of(a).color().filled(),
                    )
                }),
        )
        .map_err(|x| e(&x))?;
    // The paper's window over the study's heights (mean +/- 2 sd).
    let (y0, y1) = (
        study::HEIGHT_M.mean - 2.0 * study::HEIGHT_M.sd,
        study::HEIGHT_M.mean + 2.0 * study::HEIGHT_M.sd,
    );
    chart
        .draw_series(std::iter::once(Rectangle::new(
            [(paper.0, y0), (paper.1, y1)],
            BLACK.stroke_width(3),
        )))
        .map_err(|x| e(&x))?;
    Ok(())
}

/// A histogram of transition times, 0 to 18 s, with the paper's mean and mean +/- sd dashed.
fn times_panel(area: &SweepArea, title: &str, times: &[f64], paper: Spread) -> Result<(), String> {
    let e = |x: &dyn std::fmt::Display| x.to_string();
    let bins = 24usize;
    let (t_lo, t_hi) = (0.0, 18.0);
    let width = (t_hi - t_lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    for t in times {
        let k = ((t - t_lo) / width).floor();
        if k >= 0.0 {
            if let Some(c) = counts.get_mut((k as usize).min(bins - 1)) {
                *c += 1;
            }
        }
    }
    let top_count = counts.iter().copied().max().unwrap_or(1).max(1);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 13))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(t_lo..t_hi, 0.0..f64::from(top_count) * 1.15)
        .map_err(|x| e(&x))?;
    chart
        .configure_mesh()
        .x_desc("time [s]")
        .y_desc("users")
        .draw()
        .map_err(|x| e(&x))?;
    chart
        .draw_series(counts.iter().enumerate().map(|(k, c)| {
            let x0 = t_lo + k as f64 * width;
            Rectangle::new(
                [(x0, 0.0), (x0 + width * 0.9, f64::from(*c))],
                RGBColor(31, 119, 180).filled(),
            )
        }))
        .map_err(|x| e(&x))?;
    let y = f64::from(top_count) * 1.1;
    for x in [paper.mean - paper.sd, paper.mean, paper.mean + paper.sd] {
        chart
            .draw_series(DashedLineSeries::new(
                [(x, 0.0), (x, y)],
                6,
                4,
                BLACK.stroke_width(2),
            ))
            .map_err(|x| e(&x))?;
    }
    Ok(())
}
