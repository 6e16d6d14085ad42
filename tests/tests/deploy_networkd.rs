//! The shipped systemd-networkd file brings the wheel bus up with the bit rate and restart
//! time the shipped config names: one fact, checked in one place.

#[test]
fn networkd_can0_matches_the_motor_config() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cfg_text = std::fs::read_to_string(root.join("deploy/config/qolo.toml")).unwrap();
    let cfg = qolo_config::Config::from_toml_str(&cfg_text).unwrap();
    let network =
        std::fs::read_to_string(root.join("deploy/networkd/80-qolo-can0.network")).unwrap();
    let value = |key: &str| {
        network
            .lines()
            .find_map(|l| l.trim().strip_prefix(key)?.strip_prefix('='))
            .map(str::trim)
            .unwrap_or_else(|| panic!("{key}= missing"))
            .to_string()
    };
    assert_eq!(value("Name"), cfg.motor.interface);
    assert_eq!(value("BitRate"), cfg.motor.bitrate.to_string());
    assert_eq!(value("RestartSec"), format!("{}ms", cfg.motor.restart_ms));
}
