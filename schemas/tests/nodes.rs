//! `devices.nodes` (schema version 2): old calibrations keep reading, new
//! ones are checked, and a typo is still an error.

use lightstage_schemas::{DomeCalibration, DomeDevices, NodeAssignment, SimDomeSpec};

fn dome_with(nodes: &[(&str, &str, Vec<u32>)]) -> DomeCalibration {
    let mut dome = DomeCalibration::simulated(&SimDomeSpec::default());
    dome.devices = Some(DomeDevices {
        sync: Some("hid://16c0:05df".into()),
        led_buses: [(0, "serial:///dev/ttyUSB0".to_string())].into(),
        led_outputs: Vec::new(),
        nodes: nodes
            .iter()
            .map(|(n, u, c)| {
                (
                    n.to_string(),
                    NodeAssignment {
                        url: u.to_string(),
                        cameras: c.clone(),
                        tls_sha256: None,
                    },
                )
            })
            .collect(),
    });
    dome
}

fn field_of(dome: &DomeCalibration) -> String {
    dome.validate().expect_err("should be refused").field
}

#[test]
fn a_version_1_calibration_without_nodes_still_reads() {
    let mut dome = dome_with(&[]);
    dome.schema_version = 1;
    let text = serde_json::to_string(&dome).unwrap();
    assert!(
        !text.contains("\"nodes\""),
        "no nodes key is written when there are none"
    );
    let back: DomeCalibration = lightstage_schemas::from_json_str("dome", &text).unwrap();
    back.validate().unwrap();
    assert!(back.devices.unwrap().nodes.is_empty());
}

#[test]
fn nodes_round_trip_and_validate() {
    let dome = dome_with(&[
        ("node-a", "http://10.0.0.11:8470", vec![0, 2]),
        ("node_b", "http://10.0.0.12:8470", vec![1]),
    ]);
    dome.validate().unwrap();
    let text = serde_json::to_string(&dome).unwrap();
    let back: DomeCalibration = lightstage_schemas::from_json_str("dome", &text).unwrap();
    assert_eq!(back, dome);
}

#[test]
fn nodes_need_schema_version_2() {
    let mut dome = dome_with(&[("a", "http://h:1", vec![0])]);
    dome.schema_version = 1;
    assert_eq!(field_of(&dome), "schema_version");
}

#[test]
fn a_camera_under_two_nodes_or_none_of_the_domes_is_refused() {
    let dome = dome_with(&[
        ("a", "http://h:1", vec![0, 1]),
        ("b", "http://h:2", vec![1]),
    ]);
    let e = dome.validate().unwrap_err();
    assert_eq!(e.field, "devices.nodes.b.cameras");
    assert!(e.to_string().contains("camera 1 is also under a"), "{e}");
    let dome = dome_with(&[("a", "http://h:1", vec![9999])]);
    assert_eq!(field_of(&dome), "devices.nodes.a.cameras");
    let dome = dome_with(&[("a", "http://h:1", vec![])]);
    assert_eq!(field_of(&dome), "devices.nodes.a.cameras");
}

#[test]
fn names_and_urls_are_checked() {
    for bad in ["", "controller", "-x", "a b", "../x", &"n".repeat(65)] {
        let dome = dome_with(&[(bad, "http://h:1", vec![0])]);
        assert_eq!(field_of(&dome), "devices.nodes", "{bad:?}");
    }
    for bad in ["ftp://h", "h:8470", "http://", ""] {
        let dome = dome_with(&[("a", bad, vec![0])]);
        assert_eq!(field_of(&dome), "devices.nodes.a.url", "{bad:?}");
    }
}

#[test]
fn an_unknown_key_under_a_node_is_an_error_naming_it() {
    let dome = dome_with(&[("a", "http://h:1", vec![0])]);
    let mut v = serde_json::to_value(&dome).unwrap();
    v["devices"]["nodes"]["a"]["camera"] = serde_json::json!([1]);
    let e = lightstage_schemas::from_json_str::<DomeCalibration>("dome", &v.to_string())
        .unwrap_err()
        .to_string();
    assert!(e.contains("devices.nodes.a"), "{e}");
}

const PIN: &str = "0123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef";

fn pinned(url: &str, pin: Option<&str>) -> DomeCalibration {
    let mut dome = dome_with(&[("node-a", url, vec![0])]);
    let devices = dome.devices.as_mut().unwrap();
    devices.nodes.get_mut("node-a").unwrap().tls_sha256 = pin.map(str::to_owned);
    dome
}

#[test]
fn an_https_node_needs_its_certificate_pin_and_http_takes_none() {
    pinned("https://10.0.0.11:8470", Some(PIN))
        .validate()
        .unwrap();
    let colons = PIN
        .as_bytes()
        .chunks(2)
        .map(|c| std::str::from_utf8(c).unwrap().to_ascii_uppercase())
        .collect::<Vec<_>>()
        .join(":");
    pinned("https://10.0.0.11:8470", Some(&colons))
        .validate()
        .unwrap();
    for (url, pin) in [
        ("https://10.0.0.11:8470", None),
        ("http://10.0.0.11:8470", Some(PIN)),
        ("https://10.0.0.11:8470", Some(&PIN[1..])),
        (
            "https://10.0.0.11:8470",
            Some("zz23456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef"),
        ),
    ] {
        assert_eq!(
            field_of(&pinned(url, pin)),
            "devices.nodes.node-a.tls_sha256",
            "{url} {pin:?}"
        );
    }
}

#[test]
fn a_pin_needs_schema_version_6_and_round_trips() {
    let mut dome = pinned("https://10.0.0.11:8470", Some(PIN));
    let text = serde_json::to_string(&dome).unwrap();
    let back: DomeCalibration = lightstage_schemas::from_json_str("dome", &text).unwrap();
    assert_eq!(back, dome);
    dome.schema_version = 5;
    assert_eq!(field_of(&dome), "schema_version");
    // A version-5 file without pins still reads and validates.
    let mut old = dome_with(&[("node-a", "http://10.0.0.11:8470", vec![0])]);
    old.schema_version = 5;
    let text = serde_json::to_string(&old).unwrap();
    assert!(!text.contains("tls_sha256"));
    let back: DomeCalibration = lightstage_schemas::from_json_str("dome", &text).unwrap();
    back.validate().unwrap();
}

#[test]
fn fingerprints_parse_in_both_printed_forms() {
    use lightstage_schemas::nodes::{format_tls_sha256, parse_tls_sha256};
    let bytes = parse_tls_sha256(PIN).unwrap();
    assert_eq!(format_tls_sha256(&bytes), PIN);
    let openssl = "01:23:45:67:89:AB:CD:EF:01:23:45:67:89:AB:CD:EF:01:23:45:67:89:AB:CD:EF:01:23:45:67:89:AB:CD:EF";
    assert_eq!(parse_tls_sha256(openssl).unwrap(), bytes);
    for bad in [
        "",
        "01:23",
        &PIN[2..],
        "0:123456789abcdef0123456789abcdef0123456789abcdef0123456789abcdef",
        "+1",
    ] {
        assert!(parse_tls_sha256(bad).is_err(), "{bad}");
    }
}
