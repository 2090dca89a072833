//! SocketCAN must compile and fail with a clear message on machines without
//! AF_CAN or without the interface.

use mbfc_can::transport::{CanError, SocketCanBus};

#[test]
fn open_can0_reports_unavailable() {
    match SocketCanBus::open("can0") {
        Err(e @ CanError::Unavailable { .. }) => {
            let msg = e.to_string();
            match e.raw_os_error() {
                Some(97) => assert!(msg.contains("AF_CAN"), "{msg}"),
                Some(19) => assert!(msg.contains("can0") && msg.contains("not found"), "{msg}"),
                other => assert!(
                    msg.contains("AF_CAN") || msg.contains("can0"),
                    "errno {other:?}: {msg}"
                ),
            }
        }
        // A machine with real CAN hardware named can0.
        Ok(bus) => assert_eq!(bus.name().to_string(), "can0"),
        Err(e) => panic!("expected Unavailable, got {e:?}"),
    }
}

#[test]
fn bad_interface_names_are_refused() {
    for name in ["", "this-name-is-too-long", "a\0b"] {
        let e = SocketCanBus::open(name).unwrap_err();
        assert!(matches!(e, CanError::Unavailable { .. }));
        assert!(e.to_string().contains("invalid"), "{e}");
    }
}

#[test]
fn missing_interface_is_named() {
    if let Err(e) = SocketCanBus::open("mbfcnone7") {
        let msg = e.to_string();
        assert!(msg.contains("mbfcnone7") || msg.contains("AF_CAN"), "{msg}");
    }
}
