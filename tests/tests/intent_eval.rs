//! `qolo-intent eval --profile lasa-2019` against an independent Python implementation of
//! reference/qolo-lasa-2019.md (tests/oracle/lasa2019.py) on random inputs.

mod common;
use common::*;
use std::io::Write;
use std::process::{Command, Stdio};

/// Inputs covering every region: random voltages around the calibration zeros and across the
/// range (xorshift, fixed seed, so a failure reproduces).
fn inputs(n: usize) -> String {
    const Z: [f64; 10] = [
        433.0, 1227.0, 803.0, 314.0, 906.0, 930.0, 1047.0, 195.0, 237.0, 159.0,
    ];
    let mut s = 0x9E37_79B9_7F4A_7C15u64;
    let mut rnd = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut text = String::new();
    for _ in 0..n {
        let mode = rnd();
        let line: Vec<String> = Z
            .iter()
            .map(|z| {
                let v = if mode < 0.4 {
                    z + rnd() * 3300.0 - 300.0
                } else if mode < 0.8 {
                    z + [0.0, 0.0, 800.0, 1500.0, 4000.0][(rnd() * 5.0) as usize % 5] * rnd()
                } else {
                    rnd() * 5000.0
                };
                format!("{v:.3}")
            })
            .collect();
        text.push_str(&line.join(" "));
        text.push('\n');
    }
    text
}

fn pipe(mut cmd: Command, input: &str) -> String {
    let mut child = cmd
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn");
    // feed stdin from a thread while reading stdout, or both pipes fill and block
    let mut stdin = child.stdin.take().unwrap();
    let text = input.to_owned();
    let feeder = std::thread::spawn(move || stdin.write_all(text.as_bytes()));
    let out = child.wait_with_output().unwrap();
    feeder.join().unwrap().unwrap();
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn lasa_2019_matches_the_reference_oracle() {
    let input = inputs(20_000);
    let mut ours = Command::new(bin_dir().join("qolo-intent"));
    ours.args(["eval", "--profile", "lasa-2019"]);
    let mut oracle = Command::new("python3");
    oracle.arg(root().join("tests/oracle/lasa2019.py"));
    let a = pipe(ours, &input);
    let b = pipe(oracle, &input);
    let (mut n, mut moving) = (0, 0);
    for (la, lb) in a.lines().zip(b.lines()) {
        let pa: Vec<f64> = la.split(' ').map(|x| x.parse().unwrap()).collect();
        let pb: Vec<f64> = lb.split(' ').map(|x| x.parse().unwrap()).collect();
        assert!(
            (pa[0] - pb[0]).abs() < 1e-9 && (pa[1] - pb[1]).abs() < 1e-9,
            "line {n}: ours {la}, reference {lb}"
        );
        if pa[0] != 0.0 || pa[1] != 0.0 {
            moving += 1;
        }
        n += 1;
    }
    assert_eq!(n, 20_000);
    assert!(
        moving > 5_000,
        "the inputs must exercise the regions, not only neutral: {moving}"
    );
}

#[test]
fn eval_refuses_a_short_line_naming_it() {
    let mut cmd = Command::new(bin_dir().join("qolo-intent"));
    cmd.args(["eval"]);
    let mut child = cmd
        .stdin(Stdio::piped())
        .stderr(Stdio::piped())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(b"1 2 3\n").unwrap();
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 1: expected 10 voltages"));
}
