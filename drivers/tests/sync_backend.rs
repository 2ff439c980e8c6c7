//! The hidapi backend on a host without the sync generator (this one has no
//! hidraw devices): every path gives a typed error, none panics.
#![cfg(feature = "hid")]

use lightstage_drivers::sync::SyncError;
use lightstage_drivers::sync::backend::{HidBackend, enumerate};
use lightstage_drivers::uri::DeviceUri;

#[test]
fn an_unknown_device_gives_an_error_naming_it() {
    let uri: DeviceUri = "hid://16c0:05df/NO-SUCH-SERIAL".parse().unwrap();
    let err = HidBackend::open(&uri).unwrap_err();
    println!("{err}");
    match &err {
        // Either HID initialised and the device is not there, or HID
        // itself is unavailable; both must say so plainly.
        SyncError::DeviceNotFound { uri } => {
            assert_eq!(uri, "hid://16c0:05df/NO-SUCH-SERIAL");
            assert!(
                err.to_string()
                    .contains("no HID device matches hid://16c0:05df/NO-SUCH-SERIAL")
            );
        }
        SyncError::HidUnavailable { reason } => {
            assert!(!reason.is_empty());
            assert!(err.to_string().starts_with("HID is unavailable"));
        }
        other => panic!("unexpected error {other:?}"),
    }
}

#[test]
fn a_uri_of_another_scheme_is_refused() {
    let uri: DeviceUri = "serial:///dev/ttyUSB0".parse().unwrap();
    let err = HidBackend::open(&uri).unwrap_err();
    assert!(matches!(err, SyncError::NotAHidUri { .. }), "{err}");
    assert!(
        err.to_string()
            .contains("serial:///dev/ttyUSB0?baud=3000000"),
        "{err}"
    );
    assert!(err.to_string().contains("hid://VID:PID"), "{err}");
}

#[test]
fn enumeration_lists_devices_or_says_hid_is_unavailable() {
    match enumerate() {
        Ok(devices) => {
            // Whatever is listed must be openable by its own URI's shape.
            for d in devices {
                assert!(
                    matches!(d.uri(), DeviceUri::Hid { vid, pid, .. } if vid == d.vid && pid == d.pid)
                );
            }
        }
        Err(e) => assert!(matches!(e, SyncError::HidUnavailable { .. }), "{e}"),
    }
}
