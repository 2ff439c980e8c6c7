//! The rusb backend on a machine that may have no usbfs: clear errors, no panics.
#![cfg(feature = "usb")]

use lightstage_drivers::u3v::TransportError;
use lightstage_drivers::u3v::backend::{RusbTransport, enumerate};
use lightstage_drivers::uri::DeviceUri;

#[test]
fn enumerate_reports_usb_unavailable_or_lists_without_panicking() {
    let result = enumerate();
    eprintln!("enumerate() on this machine: {result:?}");
    match result {
        Err(TransportError::UsbUnavailable { reason }) => {
            assert!(reason.contains("libusb"), "{reason}");
        }
        Ok(devices) => {
            for d in devices {
                let uri = d.uri().to_string();
                assert!(uri.starts_with("u3v://"));
                assert_eq!(uri.parse::<DeviceUri>().ok(), Some(d.uri()));
            }
        }
        Err(other) => panic!("unexpected error kind: {other}"),
    }
}

#[test]
fn opening_an_absent_camera_is_an_error_naming_it() {
    let err = RusbTransport::open(0x1234, 0x5678, Some("NOPE")).unwrap_err();
    match err {
        TransportError::UsbUnavailable { .. } => {}
        TransportError::Io { message } => {
            assert!(message.contains("1234:5678"), "{message}");
            assert!(message.contains("NOPE"), "{message}");
        }
        other => panic!("unexpected error kind: {other}"),
    }
}

#[test]
fn open_uri_names_the_device_or_refuses_other_schemes() {
    let uri: DeviceUri = "u3v://1234:5678/NOPE".parse().unwrap();
    match RusbTransport::open_uri(&uri).unwrap_err() {
        TransportError::UsbUnavailable { .. } => {}
        TransportError::Io { message } => assert!(message.contains("NOPE"), "{message}"),
        other => panic!("unexpected error kind: {other}"),
    }
    let uri: DeviceUri = "sim://dome/cam/0".parse().unwrap();
    let err = RusbTransport::open_uri(&uri).unwrap_err();
    assert!(err.to_string().contains("sim://dome/cam/0"), "{err}");
}
