//! SocketCAN must compile and fail with a clear message on machines without
//! AF_CAN or without the interface. Each test first works out, with plain
//! syscalls and sysfs, what this machine must give (this CI kernel has no
//! AF_CAN: socket(AF_CAN) fails with EAFNOSUPPORT), then demands exactly that.

use mbfc_can::transport::{CanError, SocketCanBus};

/// What the kernel says to a bare `socket(AF_CAN, SOCK_RAW, CAN_RAW)`:
/// `None` when it has AF_CAN, else the errno.
fn af_can_errno() -> Option<i32> {
    // SAFETY: plain socket(2); the fd is closed right away.
    let fd = unsafe { libc::socket(libc::AF_CAN, libc::SOCK_RAW, libc::CAN_RAW) };
    if fd < 0 {
        return std::io::Error::last_os_error().raw_os_error();
    }
    // SAFETY: our own fd, unused afterwards.
    unsafe { libc::close(fd) };
    None
}

/// Whether the kernel has a network interface of this name.
fn interface_exists(name: &str) -> bool {
    std::path::Path::new("/sys/class/net").join(name).exists()
}

/// The one outcome `SocketCanBus::open(name)` must give on this machine.
fn check_open(name: &str) {
    let got = SocketCanBus::open(name);
    match (af_can_errno(), interface_exists(name)) {
        (Some(errno), _) => {
            let e = got.err().unwrap_or_else(|| {
                panic!("socket(AF_CAN) fails here (errno {errno}) but {name} opened")
            });
            assert!(matches!(e, CanError::Unavailable { .. }), "{e:?}");
            assert_eq!(e.raw_os_error(), Some(errno), "{e}");
            if errno == libc::EAFNOSUPPORT {
                assert!(e.to_string().contains("AF_CAN"), "{e}");
            }
        }
        // AF_CAN and the interface: it opens (real or virtual CAN hardware).
        (None, true) => {
            let bus = got.unwrap_or_else(|e| panic!("{name} exists but did not open: {e}"));
            assert_eq!(bus.name().to_string(), name);
        }
        (None, false) => {
            let Err(e) = got else {
                panic!("{name} opened, but this machine has no such interface")
            };
            assert_eq!(e.raw_os_error(), Some(libc::ENODEV), "{e}");
            let msg = e.to_string();
            assert!(msg.contains(name) && msg.contains("not found"), "{msg}");
        }
    }
}

#[test]
fn open_can0_gives_what_this_machine_must() {
    check_open("can0");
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
    // No machine has this interface: it fails either way, for the reason above.
    assert!(!interface_exists("mbfcnone7"));
    check_open("mbfcnone7");
}
