//! The ADS1256 driver against the register-level emulator: what goes on the wire, what the
//! chip ends up configured to, which input each code belongs to, and every way start-up and
//! sweeps fail.

mod common;
use common::*;
use proptest::prelude::*;
use qolo_config::{AdcConfig, CHANNELS};
use qolo_sensors::ads1256::{cmd, mux, reg, Ads1256, AdsError, ChipSetup, DRATE_30K};
use qolo_sensors::ads1256_emu::{board, driver, EmuDelay, EmuDrdy, EmuSpi, SharedBoard};
use qolo_sensors::mv_to_code;
use qolo_sensors::sweep::{plan, SweepError};

const TIMEOUT_US: u32 = 5_000;

fn setup(inputs: &[u8]) -> ChipSetup {
    let mut s = ChipSetup {
        drate: DRATE_30K,
        pga: 0,
        buffer: true,
        auto_calibration: true,
        inputs: [0; 8],
        n_inputs: inputs.len(),
    };
    for (d, a) in s.inputs.iter_mut().zip(inputs) {
        *d = *a;
    }
    s
}

fn chip(b: &SharedBoard, i: usize, inputs: &[u8]) -> Ads1256<EmuSpi, EmuDrdy> {
    driver(b, i, setup(inputs))
}

#[test]
fn start_up_puts_reset_id_check_setup_readback_and_calibration_on_the_wire() {
    let b = board(1, 1_920_000);
    b.borrow_mut().chips[0].record_wire = true;
    let mut c = chip(&b, 0, &[2, 3]);
    c.init(&mut EmuDelay { board: b.clone() }, TIMEOUT_US)
        .expect("init");
    let wire = b.borrow().chips[0].wire.clone();
    // STATUS: ACAL | BUFEN; MUX: AIN2 against AINCOM; ADCON: PGA 1; DRATE 30 kSPS.
    let expected: Vec<Vec<u8>> = vec![
        vec![cmd::RESET],
        vec![cmd::SDATAC],
        vec![cmd::RREG | reg::STATUS, 0],
        vec![cmd::WREG | reg::STATUS, 3, 0x06, 0x28, 0x00, 0xF0],
        vec![cmd::RREG | reg::STATUS, 3],
        vec![cmd::SELFCAL],
        // SYNC, t11, WAKEUP under one chip select: the first conversion starts.
        vec![cmd::SYNC, cmd::WAKEUP],
    ];
    // DRDY polls are not SPI traffic: the wire holds exactly the commands.
    assert_eq!(wire, expected);
    let chip = &b.borrow().chips[0];
    assert_eq!(chip.register(reg::MUX), mux(2));
    assert_eq!(chip.register(reg::DRATE), 0xF0);
    assert_eq!(chip.register(reg::STATUS) & 0x0E, 0x06);
    assert!(chip.violations.is_empty(), "{:?}", chip.violations);
}

#[test]
fn a_cycle_selects_the_next_input_then_reads_the_previous_one() {
    let b = board(1, 1_920_000);
    b.borrow_mut().chips[0].input_mv = [100.0, 200.0, 300.0, 400.0, 0.0, 0.0, 0.0, 0.0];
    let mut c = chip(&b, 0, &[0, 1, 2, 3]);
    let mut d = EmuDelay { board: b.clone() };
    c.init(&mut d, TIMEOUT_US).expect("init");
    b.borrow_mut().chips[0].record_wire = true;
    for k in 0..8 {
        c.wait_ready(&mut d, TIMEOUT_US, "test").expect("ready");
        let (idx, code) = c.read_and_advance().expect("read");
        assert_eq!(idx, k % 4);
        assert_eq!(code, mv_to_code(100.0 * (idx as f64 + 1.0)), "cycle {k}");
    }
    let chip = &b.borrow().chips[0];
    // The first cycle wrote AIN1 to MUX while it read AIN0's conversion.
    assert_eq!(
        chip.wire[0],
        vec![
            cmd::WREG | reg::MUX,
            0,
            mux(1),
            cmd::SYNC,
            cmd::WAKEUP,
            cmd::RDATA
        ]
    );
    assert!(chip.violations.is_empty(), "{:?}", chip.violations);
}

#[test]
fn negative_inputs_sign_extend_through_the_wire() {
    let b = board(1, 1_920_000);
    b.borrow_mut().chips[0].input_mv[0] = -1234.5;
    let mut c = chip(&b, 0, &[0]);
    let mut d = EmuDelay { board: b.clone() };
    c.init(&mut d, TIMEOUT_US).expect("init");
    c.wait_ready(&mut d, TIMEOUT_US, "test").expect("ready");
    let (_, code) = c.read_and_advance().expect("read");
    assert_eq!(code, mv_to_code(-1234.5));
    assert!(code < 0);
}

#[test]
fn the_gain_is_written_to_adcon_and_scales_the_code() {
    let b = board(1, 1_920_000);
    b.borrow_mut().chips[0].input_mv[0] = 500.0;
    b.borrow_mut().chips[0].record_wire = true;
    let mut c = driver(
        &b,
        0,
        ChipSetup {
            pga: 2,
            ..setup(&[0])
        },
    );
    let mut d = EmuDelay { board: b.clone() };
    c.init(&mut d, TIMEOUT_US).expect("init");
    assert_eq!(b.borrow().chips[0].wire[3][4], 0x02, "ADCON carries PGA 4");
    c.wait_ready(&mut d, TIMEOUT_US, "test").expect("ready");
    let (_, code) = c.read_and_advance().expect("read");
    assert_eq!(code, mv_to_code(2000.0));
}

#[test]
fn a_setup_without_inputs_or_past_ain7_is_refused_before_any_traffic() {
    for (inputs, n) in [
        ([0u8; 8], 0usize),
        ([8, 0, 0, 0, 0, 0, 0, 0], 1),
        ([0; 8], 9),
    ] {
        let b = board(1, 1_920_000);
        b.borrow_mut().chips[0].record_wire = true;
        let mut c = driver(
            &b,
            0,
            ChipSetup {
                inputs,
                n_inputs: n,
                ..setup(&[0])
            },
        );
        let err = c
            .init(&mut EmuDelay { board: b.clone() }, TIMEOUT_US)
            .expect_err("bad setup");
        assert!(
            matches!(err, AdsError::BadSetup(_)),
            "{inputs:?} x{n}: {err:?}"
        );
        assert!(b.borrow().chips[0].wire.is_empty());
    }
    // All eight, AIN7 included, is a valid set-up.
    let b = board(1, 1_920_000);
    let mut c = chip(&b, 0, &[0, 1, 2, 3, 4, 5, 6, 7]);
    c.init(&mut EmuDelay { board: b.clone() }, TIMEOUT_US)
        .expect("eight inputs");
}

#[test]
fn a_chip_with_another_id_is_refused() {
    let b = board(1, 1_920_000);
    b.borrow_mut().chips[0].id = 5;
    let mut c = chip(&b, 0, &[0]);
    let err = c
        .init(&mut EmuDelay { board: b.clone() }, TIMEOUT_US)
        .expect_err("wrong id");
    assert_eq!(err, AdsError::WrongId(5));
    assert!(err.to_string().contains("chip id 5 (expected 3)"), "{err}");
}

#[test]
fn a_setup_that_does_not_read_back_is_refused() {
    let b = board(1, 1_920_000);
    b.borrow_mut().chips[0].ignore_writes = true;
    let mut c = chip(&b, 0, &[4]);
    let err = c
        .init(&mut EmuDelay { board: b.clone() }, TIMEOUT_US)
        .expect_err("read-back");
    assert!(
        matches!(
            err,
            AdsError::ReadBack {
                reg: 0,
                wrote: 0x06,
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn a_silent_chip_times_out_at_reset_and_in_a_sweep() {
    let b = board(1, 1_920_000);
    b.borrow_mut().chips[0].silent = true;
    let mut c = chip(&b, 0, &[0]);
    let start = b.borrow().now_ns;
    let err = c
        .init(&mut EmuDelay { board: b.clone() }, 2_000)
        .expect_err("timeout");
    assert_eq!(
        err,
        AdsError::Timeout {
            during: "reset",
            waited_us: 2_000
        }
    );
    let waited = b.borrow().now_ns - start;
    assert!(
        (2_000_000..2_100_000).contains(&waited),
        "waited {waited} ns"
    );

    // Chip 1 of two dies after start-up: the sweep names it.
    let b = board(2, 1_920_000);
    let cfg = AdcConfig::default();
    let mut band = band(&b, &cfg);
    let mut d = EmuDelay { board: b.clone() };
    band.init(&mut d, TIMEOUT_US).expect("init");
    band.sweep(&mut d, 1_000).expect("first sweep");
    b.borrow_mut().chips[1].silent = true;
    let err = band.sweep(&mut d, 1_000).expect_err("timeout");
    assert_eq!(err.chip, 1);
    assert!(matches!(
        err,
        SweepError {
            error: AdsError::Timeout { .. },
            ..
        }
    ));
}

#[test]
fn reading_data_before_t6_is_a_protocol_violation_the_emulator_reports() {
    use embedded_hal::spi::{Operation, SpiDevice};
    let b = board(1, 1_920_000);
    let mut spi = EmuSpi {
        board: b.clone(),
        chip: 0,
    };
    let mut data = [0u8; 3];
    spi.transaction(&mut [Operation::Write(&[cmd::RDATA]), Operation::Read(&mut data)])
        .expect("spi");
    let v = b.borrow().chips[0].violations.clone();
    assert!(v.first().is_some_and(|v| v.contains("t6")), "{v:?}");
}

#[test]
fn a_command_right_after_sync_is_a_protocol_violation_the_emulator_reports() {
    use embedded_hal::spi::SpiDevice;
    let b = board(1, 1_920_000);
    let mut spi = EmuSpi {
        board: b.clone(),
        chip: 0,
    };
    spi.write(&[cmd::SYNC, cmd::WAKEUP]).expect("spi");
    let v = b.borrow().chips[0].violations.clone();
    assert!(v.first().is_some_and(|v| v.contains("t11")), "{v:?}");
}

#[test]
fn two_chips_sweep_all_ten_channels_in_bar_order_within_the_period() {
    let b = board(2, 1_920_000);
    let cfg = AdcConfig::default();
    set_ramp(&b, &cfg);
    let mut band = band(&b, &cfg);
    let mut d = EmuDelay { board: b.clone() };
    band.init(&mut d, TIMEOUT_US).expect("init");
    let start = b.borrow().now_ns;
    let sweeps = 100;
    for _ in 0..sweeps {
        let codes = band.sweep(&mut d, TIMEOUT_US).expect("sweep");
        for (bar, code) in codes.iter().enumerate() {
            assert_eq!(Some(code), ramp_codes().get(bar), "bar {bar}");
        }
    }
    let per_sweep_ns = (b.borrow().now_ns - start) / sweeps;
    assert!(per_sweep_ns < 2_500_000, "{per_sweep_ns} ns per sweep");
    for c in &b.borrow().chips {
        assert!(c.violations.is_empty(), "{:?}", c.violations);
    }
}

#[test]
fn the_plan_refuses_a_map_that_reads_an_input_twice_or_leaves_a_chip_idle() {
    let mut cfg = AdcConfig::default();
    cfg.channel_map[9] = [0, 0];
    assert!(plan(&cfg).unwrap_err().contains("read twice"));
    let mut cfg = AdcConfig::default();
    for (i, p) in cfg.channel_map.iter_mut().enumerate() {
        *p = [0, (i % 8) as u8];
    }
    assert!(plan(&cfg).unwrap_err().contains("read twice"));
    // Eight on chip 0, two on chip 1.
    let mut cfg = AdcConfig {
        channel_map: std::array::from_fn(|i| {
            if i < 8 {
                [0, i as u8]
            } else {
                [1, i as u8 - 8]
            }
        }),
        ..AdcConfig::default()
    };
    assert!(plan(&cfg).is_ok());
    cfg.spi_devices.push("/dev/spidev2.1".into());
    assert!(plan(&cfg)
        .unwrap_err()
        .contains("reads nothing from chip 2"));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Whatever the voltages, each bar channel gets its own input's code, never a neighbour's.
    #[test]
    fn every_channel_reads_its_own_input(mv in proptest::array::uniform10(-5000.0f64..5000.0)) {
        let b = board(2, 1_920_000);
        let cfg = AdcConfig::default();
        for (bar, [chip, ain]) in cfg.channel_map.iter().enumerate() {
            b.borrow_mut().chips[usize::from(*chip)].input_mv[usize::from(*ain)] = mv[bar];
        }
        let mut band = band(&b, &cfg);
        let mut d = EmuDelay { board: b.clone() };
        band.init(&mut d, TIMEOUT_US).expect("init");
        let codes = band.sweep(&mut d, TIMEOUT_US).expect("sweep");
        let want: [i32; CHANNELS] = std::array::from_fn(|i| mv_to_code(mv[i]));
        prop_assert_eq!(codes, want);
    }
}
