//! The rusb backend on a machine that may have no usbfs: clear errors, no panics.
#![cfg(feature = "usb")]

use lightstage_drivers::u3v::TransportError;
use lightstage_drivers::u3v::backend::{RusbTransport, enumerate};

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
                assert!(d.uri().starts_with("u3v://"));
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
