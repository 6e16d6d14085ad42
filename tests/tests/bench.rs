//! `qolo bench` end to end: the mesh, its floors and its peer each run and report figures a
//! person can trust (every chain ran and delivered, every report whole, every process
//! measured). The figures themselves, rates, delivered fractions and latencies included, are
//! not judged here (debug builds on a shared VM, where a stall moves them): BENCHMARKS.md has
//! them.

mod common;
use common::*;

#[test]
fn bench_runs_the_mesh_its_floors_and_its_peer_and_judges_the_targets() {
    let _one_at_a_time = MESH.lock().unwrap_or_else(|e| e.into_inner());
    let dir = std::env::temp_dir().join(instance("bench"));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("bench.json");
    let leftovers = || {
        std::fs::read_dir("/dev/shm")
            .map(|d| {
                d.flatten()
                    .filter(|e| {
                        let n = e.file_name().to_string_lossy().into_owned();
                        n.starts_with("iox2_bench") || n.starts_with("qolo_bench")
                    })
                    .count()
            })
            .unwrap_or(0)
    };
    let before = leftovers();
    let out = run(
        "qolo",
        &[
            "bench",
            "--duration-s",
            "2",
            "--json",
            json.to_str().unwrap(),
        ],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let runs = doc["runs"].as_array().unwrap();
    let chains: Vec<&str> = runs.iter().map(|r| r["what"].as_str().unwrap()).collect();
    assert_eq!(
        chains,
        [
            "mesh",
            "iceoryx2",
            "iceoryx2-ppoll",
            "iceoryx2-futex",
            "iceoryx2-semaphore",
            "inproc",
            "uds"
        ]
    );
    for r in runs {
        let rep = &r["report"];
        let cycles = rep["cycles"].as_f64().unwrap();
        let delivered = rep["delivered"].as_f64().unwrap();
        let what = &r["what"];
        // Every chain ran and carried samples end to end. How many cycles fit in 2 s and
        // which fraction got through are the machine's figures, not behaviour: a stall of a
        // shared VM drops a few percent (754 of 794 in one run). They are reported by
        // `qolo bench` (`cycles`, `delivered` in its JSON; BENCHMARKS.md), not judged here.
        assert!(cycles > 0.0, "{what}: no cycle measured");
        assert!(
            0.0 < delivered && delivered <= cycles,
            "{what}: {delivered} of {cycles} delivered"
        );
        let e2e = &rep["end_to_end"];
        let (p50, p99, max) = (
            e2e["p50_us"].as_f64().unwrap(),
            e2e["p99_us"].as_f64().unwrap(),
            e2e["max_us"].as_f64().unwrap(),
        );
        // well-formed percentiles; their size is a benchmark figure (a stall moves them)
        assert!(0.0 < p50 && p50 <= p99 && p99 <= max, "{what}: {e2e}");
        assert_eq!(rep["hops"].as_array().unwrap().len(), 3, "{what}");
        for p in rep["processes"].as_array().unwrap() {
            assert!(p["cpu_us_per_cycle"].as_f64().unwrap() > 0.0, "{what}: {p}");
            assert!(p["peak_rss_kib"].as_u64().unwrap() > 0, "{what}: {p}");
        }
    }
    // the mesh's six processes are each measured
    let mut names: Vec<&str> = runs[0]["report"]["processes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    names.sort_unstable();
    assert_eq!(
        names,
        ["intent", "logger", "motor", "safety", "sensors", "sim"]
    );
    // the targets are judged, each with its figures
    let targets = doc["targets"].as_array().unwrap();
    assert!(targets.len() >= 6, "{targets:?}");
    assert!(targets.iter().all(|t| t["met"].is_boolean()), "{targets:?}");
    assert!(
        stdout.contains("targets (ratios of this run's figures)"),
        "{stdout}"
    );
    // the throwaway mesh instance is gone from /dev/shm
    assert_eq!(
        leftovers(),
        before,
        "the bench left iceoryx2 files or a lock in /dev/shm"
    );
}

#[test]
fn bench_refuses_bad_numbers_in_one_line() {
    for (arg, value) in [
        ("--duration-s", "0"),
        ("--rate-hz", "5000"),
        ("--duration-s", "nan"),
    ] {
        let out = run("qolo", &["bench", arg, value]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{arg} {value}: {stderr}");
        assert_eq!(stderr.trim().lines().count(), 1, "{stderr}");
        assert!(stderr.contains(arg), "{stderr}");
    }
}
