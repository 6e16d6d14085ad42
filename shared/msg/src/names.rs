//! The service table: one place for every service name and its QoS.

use crate::*;

/// Quality-of-service settings of one service. Every process opens a service with the same
/// settings, taken from here, so that open and create always agree.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a late subscriber receives on connect. Control data: 0 (old data is no data).
    pub history: usize,
    /// Largest buffer a subscriber may ask for.
    pub subscriber_max_buffer: usize,
    /// Publishers allowed at once. 1 for commands.
    pub max_publishers: usize,
    /// Subscribers allowed at once.
    pub max_subscribers: usize,
    /// Nodes that may open the service.
    pub max_nodes: usize,
}

/// A payload type bound to its service.
pub trait Topic: ZeroCopySend + Copy + Default + core::fmt::Debug + Serialize + 'static {
    /// iceoryx2 service name.
    const SERVICE: &'static str;
    /// QoS of the service.
    const QOS: Qos;
    /// The header of this message.
    fn header(&self) -> &Header;
    /// The header of this message, for filling in.
    fn header_mut(&mut self) -> &mut Header;
}

/// QoS of control data: newest wins, never blocks a publisher, one publisher (a second
/// supervisor, sensors or motor process is refused at once). Twelve subscribers: at most four
/// of the mesh's own on a topic (consumers, logger, launcher), four for monitors, and four
/// that monitors always leave free for the control path's restarts. The control path asks for
/// a few samples (the newest wins); a recorder may keep up to [`RECORDER_BUFFER`].
pub const CONTROL_QOS: Qos = Qos {
    history: 0,
    subscriber_max_buffer: RECORDER_BUFFER,
    max_publishers: 1,
    max_subscribers: 12,
    max_nodes: 16,
};

/// QoS of commands (the drive command, the brake line). Only the supervisor's sealed samples
/// act (`qolo-auth`), so the transport's publisher limit is not what keeps a rogue out; spare
/// slots keep a process that opened the service first from locking the supervisor out.
pub const COMMAND_QOS: Qos = Qos {
    max_publishers: 4,
    ..CONTROL_QOS
};

/// Samples a recorder (the logger, `qolo up`'s live copy) keeps per topic between two drains:
/// 1.28 s at 400 Hz, so a machine that stalls the recorder for less than that loses nothing
/// (seen here with 64, 160 ms: beside one busy loop and a User-Mode Linux guest, every one of
/// seven scenario runs lost 10 to 213 samples of `qolo up`'s live copy).
pub const RECORDER_BUFFER: usize = 512;

/// QoS of the heartbeat: every node publishes.
pub const HEARTBEAT_QOS: Qos = Qos {
    history: 0,
    subscriber_max_buffer: RECORDER_BUFFER,
    max_publishers: 16,
    max_subscribers: 12,
    max_nodes: 24,
};

/// QoS of the sim bus towards the master: frames must not be lost at the rates we run, so
/// buffers are deep; the drives and one fault injector (a CAN flood) publish.
pub const CAN_QOS: Qos = Qos {
    history: 0,
    subscriber_max_buffer: 256,
    max_publishers: 2,
    max_subscribers: 8,
    max_nodes: 16,
};

/// QoS of the sim bus towards the drives: the master alone. (On a real bus anyone with a CAN
/// socket can send; there the master sees such frames and latches `can_spoofed`. The sim's
/// drives cannot tell senders apart, so the slot is what keeps a rogue off.)
pub const CAN_MASTER_QOS: Qos = Qos {
    max_publishers: 1,
    ..CAN_QOS
};

/// Frames from the master (motor process) to the wheel drives on the sim bus.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::sim::CanToDrives")]
pub struct CanToDrives(pub SimCanFrame);
/// Frames from the wheel drives to the master on the sim bus.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    ZeroCopySend,
    Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[repr(C)]
#[type_name("qolo::sim::CanToMaster")]
pub struct CanToMaster(pub SimCanFrame);

/// Node names, as they appear in heartbeats and in `qolo up`.
pub mod node {
    /// Sensor acquisition.
    pub const SENSORS: &str = "sensors";
    /// Intention mapper.
    pub const INTENT: &str = "intent";
    /// Safety supervisor.
    pub const SAFETY: &str = "safety";
    /// CAN motor driver.
    pub const MOTOR: &str = "motor";
    /// MCAP logger.
    pub const LOGGER: &str = "logger";
    /// Simulated plant.
    pub const SIM: &str = "sim";
    /// The control processes, in data-flow order.
    pub const CONTROL: [&str; 4] = [SENSORS, INTENT, SAFETY, MOTOR];
}

/// Something done once per service of the table (the service owner creates them all).
pub trait TopicVisitor {
    /// Why a visit failed.
    type Error;
    /// Visits the service of `T`.
    fn visit<T: Topic>(&mut self) -> Result<(), Self::Error>;
}

/// Something done once per topic the logger records and a monitor can tap.
pub trait RecordedVisitor {
    /// Why a visit failed.
    type Error;
    /// Visits the service of `T`.
    fn visit<T: crate::json::Recorded>(&mut self) -> Result<(), Self::Error>;
}

/// Whether a service exists only with the sim (its stand-ins for the hardware and the truth).
pub fn sim_only(service: &str) -> bool {
    service.starts_with("qolo/sim/")
}

/// The one list of topics: a line each (`Type: "service", QoS`, and `recorded` for what the
/// logger records and monitors tap, whose `json::Recorded` is beside its struct), in the order
/// of the data flow. `(frame)` marks a sim CAN frame, whose header is its frame's. It makes
/// each `impl Topic`, [`visit_all`] and [`visit_recorded`]: a topic added here is created by
/// the owner, recorded, tapped by `qolo health`/`echo`/`hz` and listed in their help.
macro_rules! topics {
    ( $( $ty:ident $( ($frame:ident) )? : $name:literal, $qos:ident $(, $rec:ident)? ; )+ ) => {
        $( topics!(@impl $ty $( ($frame) )?, $name, $qos); )+

        /// Visits every service of the table, in the order of the data flow.
        pub fn visit_all<V: TopicVisitor>(v: &mut V) -> Result<(), V::Error> {
            $( v.visit::<$ty>()?; )+
            Ok(())
        }

        /// Visits every topic the logger records, in the order of the data flow.
        pub fn visit_recorded<V: RecordedVisitor>(v: &mut V) -> Result<(), V::Error> {
            $( $( topics!(@recorded $rec); v.visit::<$ty>()?; )? )+
            Ok(())
        }
    };
    (@recorded recorded) => {};
    (@impl $ty:ident, $name:literal, $qos:ident) => {
        impl Topic for $ty {
            const SERVICE: &'static str = $name;
            const QOS: Qos = $qos;
            fn header(&self) -> &Header {
                &self.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.header
            }
        }
    };
    (@impl $ty:ident (frame), $name:literal, $qos:ident) => {
        impl Topic for $ty {
            const SERVICE: &'static str = $name;
            const QOS: Qos = $qos;
            fn header(&self) -> &Header {
                &self.0.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.0.header
            }
        }
    };
}

topics! {
    SimAdc: "qolo/sim/adc", CONTROL_QOS;
    SimGpio: "qolo/sim/gpio", CONTROL_QOS;
    TorsoSample: "qolo/sensors/torso", CONTROL_QOS, recorded;
    Switches: "qolo/sensors/switches", CONTROL_QOS, recorded;
    Intent: "qolo/intent/velocity", CONTROL_QOS, recorded;
    DriveCommand: "qolo/safety/drive", COMMAND_QOS, recorded;
    SafetyStatus: "qolo/safety/status", CONTROL_QOS, recorded;
    SimBrake: "qolo/sim/brake", COMMAND_QOS;
    CanToDrives(frame): "qolo/sim/can/to_drives", CAN_MASTER_QOS;
    CanToMaster(frame): "qolo/sim/can/to_master", CAN_QOS;
    WheelState: "qolo/motor/wheels", CONTROL_QOS, recorded;
    SimTruth: "qolo/sim/truth", CONTROL_QOS, recorded;
    CalibrationPrompt: "qolo/calibrate/prompt", CONTROL_QOS;
    Heartbeat: "qolo/health/heartbeat", HEARTBEAT_QOS, recorded;
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Names(Vec<&'static str>);
    impl TopicVisitor for Names {
        type Error = ();
        fn visit<T: Topic>(&mut self) -> Result<(), ()> {
            self.0.push(T::SERVICE);
            Ok(())
        }
    }

    #[test]
    fn every_service_is_visited_once() {
        let mut n = Names(Vec::new());
        visit_all(&mut n).unwrap();
        let mut sorted = n.0.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), n.0.len(), "{:?}", n.0);
        // the topics of DESIGN.md section 4 and the sim's side of the boundary
        for s in [
            "qolo/sensors/torso",
            "qolo/sensors/switches",
            "qolo/intent/velocity",
            "qolo/safety/drive",
            "qolo/safety/status",
            "qolo/motor/wheels",
            "qolo/health/heartbeat",
            "qolo/sim/adc",
            "qolo/sim/gpio",
            "qolo/sim/brake",
            "qolo/sim/truth",
            "qolo/sim/can/to_drives",
            "qolo/sim/can/to_master",
            "qolo/calibrate/prompt",
        ] {
            assert!(n.0.contains(&s), "{s} not visited");
        }
    }
}
