//! DMX outputs in the calibration (schema version 3): old calibrations keep
//! reading, and each rule names its field.

use lightstage_schemas::{
    DomeCalibration, DomeDevices, LedOutput, LightDmx, SimDomeSpec, from_json_str,
};

fn dmx_dome(url: &str) -> DomeCalibration {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec::default());
    dome.devices = Some(DomeDevices {
        sync: None,
        led_buses: Default::default(),
        led_outputs: vec![LedOutput {
            url: url.into(),
            max_refresh_hz: 44.0,
        }],
        nodes: Default::default(),
    });
    for (k, l) in dome.lights.iter_mut().enumerate() {
        l.dmx = Some(LightDmx {
            output: 0,
            universe: 1 + (k / 256) as u16,
            slot: (k % 256 * 2 + 1) as u16,
            bits: 16,
            gamma: None,
        });
    }
    dome
}

fn field_of(dome: &DomeCalibration) -> String {
    dome.validate().unwrap_err().field
}

#[test]
fn a_dmx_dome_validates_and_round_trips() {
    let dome = dmx_dome("sacn://192.0.2.2");
    dome.validate().unwrap();
    let text = serde_json::to_string(&dome).unwrap();
    let back: DomeCalibration = from_json_str("dome", &text).unwrap();
    assert_eq!(back, dome);
    // `max_refresh_hz` reads as 44 when absent; `sync` may be absent.
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut v = v;
    v["devices"]["led_outputs"][0]
        .as_object_mut()
        .unwrap()
        .remove("max_refresh_hz");
    let back: DomeCalibration = from_json_str("dome", &v.to_string()).unwrap();
    assert_eq!(back.devices.unwrap().led_outputs[0].max_refresh_hz, 44.0);
}

#[test]
fn a_version_2_calibration_with_a_sync_generator_still_reads() {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec::default());
    dome.schema_version = 2;
    let mut v = serde_json::to_value(&dome).unwrap();
    v["devices"] = serde_json::json!({
        "sync": "hid://16c0:05df",
        "led_buses": {"0": "serial:///dev/ttyUSB0"}
    });
    let back: DomeCalibration = from_json_str("dome", &v.to_string()).unwrap();
    back.validate().unwrap();
    let devices = back.devices.unwrap();
    assert_eq!(devices.sync.as_deref(), Some("hid://16c0:05df"));
    assert!(devices.led_outputs.is_empty());
    assert!(back.lights.iter().all(|l| l.dmx.is_none()));
}

#[test]
fn each_dmx_rule_names_its_field() {
    let mut d = dmx_dome("sacn://192.0.2.2");
    d.schema_version = 2;
    assert_eq!(field_of(&d), "schema_version");

    for bad in ["dmx://x", "sacn://", "artnet://a/b"] {
        let d = dmx_dome(bad);
        assert_eq!(field_of(&d), "devices.led_outputs[0].url", "{bad}");
    }
    let mut d = dmx_dome("sacn://h");
    d.devices.as_mut().unwrap().led_outputs[0].max_refresh_hz = 0.0;
    assert_eq!(field_of(&d), "devices.led_outputs[0].max_refresh_hz");

    let mut d = dmx_dome("sacn://h");
    d.lights[3].dmx.as_mut().unwrap().output = 1;
    assert_eq!(field_of(&d), "lights[3].dmx.output");
    let mut d = dmx_dome("sacn://h");
    d.lights[3].dmx.as_mut().unwrap().bits = 12;
    assert_eq!(field_of(&d), "lights[3].dmx.bits");
    let mut d = dmx_dome("sacn://h");
    d.lights[3].dmx.as_mut().unwrap().slot = 512; // 16 bits need 511 at most
    assert_eq!(field_of(&d), "lights[3].dmx.slot");
    let mut d = dmx_dome("sacn://h");
    d.lights[3].dmx.as_mut().unwrap().slot = u16::MAX;
    assert_eq!(field_of(&d), "lights[3].dmx.slot");
    // Light 4 starts on light 3's fine slot.
    let mut d = dmx_dome("sacn://h");
    d.lights[4].dmx.as_mut().unwrap().slot = 8;
    let e = d.validate().unwrap_err();
    assert_eq!(e.field, "lights[4].dmx.slot");
    assert!(e.to_string().contains("light 3"), "{e}");
    // Universe 0 is Art-Net's first Port-Address but no sACN universe.
    let mut d = dmx_dome("sacn://h");
    d.lights[0].dmx.as_mut().unwrap().universe = 0;
    assert_eq!(field_of(&d), "lights[0].dmx.universe");
    let mut d = dmx_dome("artnet://h");
    d.lights[0].dmx.as_mut().unwrap().universe = 0;
    d.lights[0].dmx.as_mut().unwrap().slot = 1;
    d.validate().unwrap();
    let mut d = dmx_dome("sacn://h");
    d.lights[0].dmx.as_mut().unwrap().gamma = Some(f64::NAN);
    assert_eq!(field_of(&d), "lights[0].dmx.gamma");
}

#[test]
fn a_typo_in_a_dmx_field_is_an_error() {
    let dome = dmx_dome("sacn://h");
    let mut v = serde_json::to_value(&dome).unwrap();
    v["lights"][0]["dmx"]["univers"] = 3.into();
    let e = from_json_str::<DomeCalibration>("dome", &v.to_string()).unwrap_err();
    assert!(e.to_string().contains("univers"), "{e}");
}
