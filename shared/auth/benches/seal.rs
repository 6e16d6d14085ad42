//! What sealing costs per sample, beside what a sample costs to copy: `cargo bench -p
//! qolo-auth`. Figures from one run on one machine; compare the ratios, not the nanoseconds.

use qolo_auth::{CommandKey, Gate, Sealed};
use qolo_msg::{DriveCommand, TorsoSample};
use std::hint::black_box;
use std::time::Instant;

const N: u32 = 200_000;

fn per_op_ns(mut f: impl FnMut(u32)) -> f64 {
    for i in 0..N / 10 {
        f(i);
    }
    let t = Instant::now();
    for i in 0..N {
        f(i);
    }
    t.elapsed().as_nanos() as f64 / f64::from(N)
}

fn bench<T: Sealed + Default>(name: &str, key: &CommandKey) {
    let copy = per_op_ns(|i| {
        let mut m = T::default();
        m.header_mut().seq = u64::from(i);
        black_box(m);
    });
    let seal = per_op_ns(|i| {
        let mut m = T::default();
        m.header_mut().seq = u64::from(i);
        key.seal(&mut m);
        black_box(m);
    });
    let mut gate = Gate::new(key.clone());
    let admit = per_op_ns(|i| {
        let mut m = T::default();
        m.header_mut().seq = u64::from(i) + 1;
        m.header_mut().stamp_ns = u64::from(i) + 1;
        key.seal(&mut m);
        black_box(gate.admit(&m)).ok();
    });
    println!(
        "{name:28} copy {copy:7.1} ns   seal {seal:7.1} ns   seal+admit {admit:7.1} ns   \
         (seal+admit per 2.5 ms cycle: {:.3} %)",
        admit / 2.5e6 * 100.0
    );
}

fn main() {
    let key = CommandKey::from_bytes([7; 32]).unwrap_or_else(|e| panic!("{e}"));
    bench::<DriveCommand>("qolo/safety/drive", &key);
    bench::<TorsoSample>("qolo/sensors/torso", &key);
}
