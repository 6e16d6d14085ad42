//! What `qolo up` records of a run: enough to judge a scenario and to report rates. The
//! recording it hands on ([`Report`]) is declared beside the assertions judged on it
//! (`qolo_sim::scenario::report`).

use qolo_mesh::{Mesh, MeshError, Sub};
use qolo_msg::*;
use qolo_sim::scenario::{AllocationSample, Rate, Report};
use std::collections::BTreeMap;

/// The recording.
pub struct Recorder {
    truth_rx: Sub<SimTruth>,
    drive_rx: Sub<DriveCommand>,
    intent_rx: Sub<Intent>,
    torso_rx: Sub<TorsoSample>,
    switches_rx: Sub<Switches>,
    status_rx: Sub<SafetyStatus>,
    wheels_rx: Sub<WheelState>,
    heartbeat_rx: Sub<Heartbeat>,
    /// Every truth sample.
    pub truth: Vec<SimTruth>,
    /// Every drive command the supervisor sealed.
    pub drive: Vec<DriveCommand>,
    /// Stamps of every intent.
    pub intent_stamps: Vec<u64>,
    /// Newest safety status.
    pub status: Option<SafetyStatus>,
    /// Every status that differs from the one before in state, inhibit or faults.
    pub status_changes: Vec<SafetyStatus>,
    /// Newest wheel state.
    pub wheels: Option<WheelState>,
    /// Per wheel state: its stamp and the largest speed commanded to an enabled drive [m/s].
    pub commanded: Vec<(u64, f64)>,
    /// Stamps at which the motor's own watchdog took over (drive command stale).
    pub watchdog_onsets: Vec<u64>,
    /// Newest heartbeat per node.
    pub heartbeats: BTreeMap<String, Heartbeat>,
    /// Every heartbeat's allocation count, with the scenario time it was received at.
    pub allocations: Vec<AllocationSample>,
    /// Per node: the pid of its newest heartbeat and when we received it.
    pub heartbeat_seen: BTreeMap<String, (u32, std::time::Instant)>,
    /// Distance from the measured wheel speeds, as the device itself knows it [m].
    pub odometry_m: f64,
    /// The most drive commands the motor has reported refused (not sealed by the supervisor).
    pub refused_max: u32,
    /// Rates per topic.
    pub rates: BTreeMap<&'static str, Rate>,
}

impl Recorder {
    /// Subscribes to everything it records. Buffers hold more than a polling period's worth.
    /// Only what the control processes sealed with `key` is recorded: a rogue's samples are
    /// neither judged nor counted in the rates.
    pub fn new(mesh: &Mesh, key: &qolo_auth::CommandKey) -> Result<Recorder, MeshError> {
        Ok(Recorder {
            truth_rx: mesh.subscriber(qolo_msg::RECORDER_BUFFER, false)?,
            drive_rx: mesh.sealed_subscriber(qolo_msg::RECORDER_BUFFER, false, key)?,
            intent_rx: mesh.sealed_subscriber(qolo_msg::RECORDER_BUFFER, false, key)?,
            torso_rx: mesh.sealed_subscriber(qolo_msg::RECORDER_BUFFER, false, key)?,
            switches_rx: mesh.sealed_subscriber(qolo_msg::RECORDER_BUFFER, false, key)?,
            status_rx: mesh.sealed_subscriber(qolo_msg::RECORDER_BUFFER, false, key)?,
            wheels_rx: mesh.sealed_subscriber(qolo_msg::RECORDER_BUFFER, false, key)?,
            heartbeat_rx: mesh.subscriber(qolo_msg::RECORDER_BUFFER, false)?,
            truth: Vec::new(),
            drive: Vec::new(),
            intent_stamps: Vec::new(),
            status: None,
            status_changes: Vec::new(),
            wheels: None,
            commanded: Vec::new(),
            watchdog_onsets: Vec::new(),
            heartbeats: BTreeMap::new(),
            allocations: Vec::new(),
            heartbeat_seen: BTreeMap::new(),
            odometry_m: 0.0,
            refused_max: 0,
            rates: BTreeMap::new(),
        })
    }

    /// Drains every subscription.
    pub fn poll(&mut self) {
        let rates = &mut self.rates;
        let truth = &mut self.truth;
        self.truth_rx.drain(|m| {
            rates
                .entry(SimTruth::SERVICE)
                .or_default()
                .observe(&m.header);
            truth.push(*m);
        });
        let drive = &mut self.drive;
        self.drive_rx.drain(|m| {
            rates
                .entry(DriveCommand::SERVICE)
                .or_default()
                .observe(&m.header);
            drive.push(*m);
        });
        let intent = &mut self.intent_stamps;
        self.intent_rx.drain(|m| {
            rates.entry(Intent::SERVICE).or_default().observe(&m.header);
            intent.push(m.header.stamp_ns);
        });
        self.torso_rx.drain(|m| {
            rates
                .entry(TorsoSample::SERVICE)
                .or_default()
                .observe(&m.header)
        });
        self.switches_rx.drain(|m| {
            rates
                .entry(Switches::SERVICE)
                .or_default()
                .observe(&m.header)
        });
        let status = &mut self.status;
        let changes = &mut self.status_changes;
        self.status_rx.drain(|m| {
            rates
                .entry(SafetyStatus::SERVICE)
                .or_default()
                .observe(&m.header);
            // a restarted supervisor (new epoch) always opens a new entry
            let why = |s: &SafetyStatus| {
                (
                    s.header.epoch,
                    s.state,
                    s.inhibit,
                    s.active_faults,
                    s.latched_faults,
                )
            };
            if changes.last().is_none_or(|l| why(l) != why(m)) {
                changes.push(*m);
            }
            *status = Some(*m);
        });
        let wheels = &mut self.wheels;
        let onsets = &mut self.watchdog_onsets;
        let odometry = &mut self.odometry_m;
        let refused = &mut self.refused_max;
        let commanded = &mut self.commanded;
        self.wheels_rx.drain(|m| {
            rates
                .entry(WheelState::SERVICE)
                .or_default()
                .observe(&m.header);
            if m.watchdog_active && wheels.is_some_and(|w| !w.watchdog_active) {
                onsets.push(m.header.stamp_ns);
            }
            if let Some(prev) = wheels.filter(|p| p.header.epoch == m.header.epoch) {
                let dt_s = m.header.stamp_ns.saturating_sub(prev.header.stamp_ns) as f64 * 1e-9;
                if m.measured_v_mps.is_finite() && dt_s < 0.1 {
                    *odometry += m.measured_v_mps.abs() * dt_s;
                }
            }
            *refused = (*refused).max(m.refused_commands);
            // a speed sent to a drive that is not enabled turns nothing
            let fastest = m
                .wheel
                .iter()
                .filter(|w| DriveState::from_u8(w.drive_state) == DriveState::Enabled)
                .map(|w| w.commanded_mps.abs())
                .fold(0.0, f64::max);
            commanded.push((m.header.stamp_ns, fastest));
            *wheels = Some(*m);
        });
        let hbs = &mut self.heartbeats;
        let seen = &mut self.heartbeat_seen;
        let allocs = &mut self.allocations;
        let t_s = self.truth.last().map(|t| t.t_s);
        self.heartbeat_rx.drain(|m| {
            if let Some(t_s) = t_s {
                allocs.push(AllocationSample {
                    node: m.node_name().to_string(),
                    t_s,
                    pid: m.pid,
                    allocations: m.allocations,
                    transport: m.transport_allocations,
                });
            }
            hbs.insert(m.node_name().to_string(), *m);
            seen.insert(
                m.node_name().to_string(),
                (m.pid, std::time::Instant::now()),
            );
        });
    }

    /// The newest truth sample.
    pub fn last_truth(&self) -> Option<&SimTruth> {
        self.truth.last()
    }

    /// What was recorded, detached from the subscriptions (which then can be closed).
    pub fn take_report(&mut self) -> Report {
        Report {
            truth: std::mem::take(&mut self.truth),
            drive: std::mem::take(&mut self.drive),
            intent_stamps: std::mem::take(&mut self.intent_stamps),
            status_changes: std::mem::take(&mut self.status_changes),
            wheels: self.wheels,
            commanded: std::mem::take(&mut self.commanded),
            watchdog_onsets: std::mem::take(&mut self.watchdog_onsets),
            heartbeats: std::mem::take(&mut self.heartbeats),
            allocations: std::mem::take(&mut self.allocations),
            rates: std::mem::take(&mut self.rates),
            lost: [
                (SimTruth::SERVICE, self.truth_rx.freshness().lost()),
                (DriveCommand::SERVICE, self.drive_rx.freshness().lost()),
                (Intent::SERVICE, self.intent_rx.freshness().lost()),
                (SafetyStatus::SERVICE, self.status_rx.freshness().lost()),
                (WheelState::SERVICE, self.wheels_rx.freshness().lost()),
            ]
            .into_iter()
            .filter(|(_, n)| *n > 0)
            .collect(),
        }
    }
}
