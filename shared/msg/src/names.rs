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

/// QoS of control data: newest wins, never blocks a publisher, one publisher.
pub const CONTROL_QOS: Qos = Qos {
    history: 0,
    subscriber_max_buffer: 64,
    max_publishers: 1,
    max_subscribers: 8,
    max_nodes: 16,
};

/// QoS of the heartbeat: every node publishes.
pub const HEARTBEAT_QOS: Qos = Qos {
    history: 0,
    subscriber_max_buffer: 64,
    max_publishers: 16,
    max_subscribers: 8,
    max_nodes: 24,
};

/// QoS of the sim bus: frames must not be lost at the rates we run, so buffers are deep.
pub const CAN_QOS: Qos = Qos {
    history: 0,
    subscriber_max_buffer: 256,
    max_publishers: 2,
    max_subscribers: 8,
    max_nodes: 16,
};

macro_rules! topic {
    ($ty:ty, $name:expr, $qos:expr) => {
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
}

topic!(TorsoSample, "qolo/sensors/torso", CONTROL_QOS);
topic!(Switches, "qolo/sensors/switches", CONTROL_QOS);
topic!(Intent, "qolo/intent/velocity", CONTROL_QOS);
topic!(DriveCommand, "qolo/safety/drive", CONTROL_QOS);
topic!(SafetyStatus, "qolo/safety/status", CONTROL_QOS);
topic!(WheelState, "qolo/motor/wheels", CONTROL_QOS);
topic!(Heartbeat, "qolo/health/heartbeat", HEARTBEAT_QOS);
topic!(SimAdc, "qolo/sim/adc", CONTROL_QOS);
topic!(SimGpio, "qolo/sim/gpio", CONTROL_QOS);
topic!(SimBrake, "qolo/sim/brake", CONTROL_QOS);
topic!(SimTruth, "qolo/sim/truth", CONTROL_QOS);

/// Frames from the master (motor process) to the wheel drives on the sim bus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("qolo::sim::CanToDrives")]
pub struct CanToDrives(pub SimCanFrame);
/// Frames from the wheel drives to the master on the sim bus.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, Serialize)]
#[repr(C)]
#[type_name("qolo::sim::CanToMaster")]
pub struct CanToMaster(pub SimCanFrame);

macro_rules! can_topic {
    ($ty:ty, $name:expr) => {
        impl Topic for $ty {
            const SERVICE: &'static str = $name;
            const QOS: Qos = CAN_QOS;
            fn header(&self) -> &Header {
                &self.0.header
            }
            fn header_mut(&mut self) -> &mut Header {
                &mut self.0.header
            }
        }
    };
}
can_topic!(CanToDrives, "qolo/sim/can/to_drives");
can_topic!(CanToMaster, "qolo/sim/can/to_master");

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
