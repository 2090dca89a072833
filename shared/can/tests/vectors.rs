//! Encoders and decoders against known byte vectors.

use mbfc_can::MonoTime;
use mbfc_can::canopen::sdo::{self, SdoAbortCode, SdoData, SdoResponse, SdoValue};
use mbfc_can::canopen::{
    Emergency, NmtCommand, NmtState, NodeId, SdoClient, SdoError, decode_heartbeat, heartbeat_frame,
};
use mbfc_can::frame::{BusError, CanFrame};
use mbfc_can::pdo::{self, FeedbackLayout, Tpdo1};
use mbfc_can::transport::cannelloni;
use std::time::Duration;

fn n1() -> NodeId {
    NodeId::new(1).unwrap()
}

fn frame(id: u16, d: &[u8]) -> CanFrame {
    CanFrame::new(id, d).unwrap()
}

#[test]
fn sdo_download_requests() {
    let mut c = SdoClient::new(n1(), Duration::from_millis(50));
    let t = MonoTime::ZERO;
    let f = c.download(0x6060, 0, SdoValue::I8(10), t).unwrap();
    assert_eq!(f.id(), 0x601);
    assert_eq!(f.data(), &[0x2F, 0x60, 0x60, 0x00, 0x0A, 0x00, 0x00, 0x00]);
    assert_eq!(
        c.on_frame(&frame(0x581, &[0x60, 0x60, 0x60, 0x00, 0, 0, 0, 0])),
        Some(Ok(SdoResponse::Downloaded {
            index: 0x6060,
            sub: 0
        }))
    );
    let f = c.download(0x1006, 0, SdoValue::U32(1000), t).unwrap();
    assert_eq!(f.data(), &[0x23, 0x06, 0x10, 0x00, 0xE8, 0x03, 0x00, 0x00]);
    c.cancel();
    let f = c.download(0x1017, 0, SdoValue::U16(50), t).unwrap();
    assert_eq!(f.data(), &[0x2B, 0x17, 0x10, 0x00, 0x32, 0x00, 0x00, 0x00]);
    c.cancel();
    let f = c.download(0x6071, 0, SdoValue::I16(-123), t).unwrap();
    assert_eq!(f.data(), &[0x2B, 0x71, 0x60, 0x00, 0x85, 0xFF, 0x00, 0x00]);
    c.cancel();
    let f = c
        .download(0x1A00, 1, SdoValue::U32(0x6041_0010), t)
        .unwrap();
    assert_eq!(f.data(), &[0x23, 0x00, 0x1A, 0x01, 0x10, 0x00, 0x41, 0x60]);
    c.cancel();
    let f = c.download(0x6064, 0, SdoValue::I32(-2), t).unwrap();
    assert_eq!(f.data(), &[0x23, 0x64, 0x60, 0x00, 0xFE, 0xFF, 0xFF, 0xFF]);
    c.cancel();
    let f = c.download(0x1600, 0, SdoValue::U8(2), t).unwrap();
    assert_eq!(f.data(), &[0x2F, 0x00, 0x16, 0x00, 0x02, 0x00, 0x00, 0x00]);
}

#[test]
fn sdo_upload_and_responses() {
    let mut c = SdoClient::new(n1(), Duration::from_millis(50));
    let t = MonoTime::ZERO;
    let f = c.upload(0x6041, 0, t).unwrap();
    assert_eq!(f.id(), 0x601);
    assert_eq!(f.data(), &[0x40, 0x41, 0x60, 0x00, 0, 0, 0, 0]);
    // 2-byte response 0x4B.
    let r = c
        .on_frame(&frame(0x581, &[0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0, 0]))
        .unwrap()
        .unwrap();
    assert_eq!(
        r,
        SdoResponse::Uploaded {
            index: 0x6041,
            sub: 0,
            data: SdoData::from_slice(&[0x37, 0x02])
        }
    );
    // 1-byte response 0x4F.
    c.upload(0x6061, 0, t).unwrap();
    let Some(Ok(SdoResponse::Uploaded { data, .. })) =
        c.on_frame(&frame(0x581, &[0x4F, 0x61, 0x60, 0x00, 0x0A, 0, 0, 0]))
    else {
        panic!()
    };
    assert_eq!((data.len(), data.as_i32()), (1, 10));
    // 4-byte response 0x43.
    c.upload(0x6076, 0, t).unwrap();
    let Some(Ok(SdoResponse::Uploaded { data, .. })) =
        c.on_frame(&frame(0x581, &[0x43, 0x76, 0x60, 0x00, 0xD0, 0x07, 0, 0]))
    else {
        panic!()
    };
    assert_eq!((data.len(), data.as_u32()), (4, 2000));
    // Abort 0x80 with code 0x06020000 LE.
    c.upload(0x2000, 0, t).unwrap();
    let abort = frame(0x581, &[0x80, 0x00, 0x20, 0x00, 0x00, 0x00, 0x02, 0x06]);
    let e = c.on_frame(&abort).unwrap().unwrap_err();
    assert_eq!(
        e,
        SdoError::Aborted {
            node: n1(),
            index: 0x2000,
            sub: 0,
            code: SdoAbortCode(0x0602_0000)
        }
    );
    let text = e.to_string();
    assert!(text.contains("node 1") && text.contains("0x2000"), "{text}");
    assert!(text.contains("object does not exist"), "{text}");
    // Server-side encoders produce the same bytes.
    assert_eq!(
        sdo::server_abort(n1(), 0x2000, 0, SdoAbortCode::NO_OBJECT),
        abort
    );
    assert_eq!(
        sdo::upload_response(n1(), 0x6041, 0, SdoData::from_slice(&[0x37, 0x02])).data(),
        &[0x4B, 0x41, 0x60, 0x00, 0x37, 0x02, 0, 0]
    );
    assert_eq!(
        sdo::upload_response(n1(), 0x1000, 0, SdoData::from_slice(&[1, 2, 3])).data()[0],
        0x47
    );
    assert_eq!(
        sdo::download_response(n1(), 0x6060, 0).data(),
        &[0x60, 0x60, 0x60, 0x00, 0, 0, 0, 0]
    );
}

#[test]
fn pdo_vectors() {
    let f = pdo::rpdo1_frame(n1(), 0x000F, -123);
    assert_eq!(f.id(), 0x201);
    assert_eq!(f.data(), &[0x0F, 0x00, 0x85, 0xFF]);
    // TPDO1 (torque layout): sw 0x1237, position 0x00012345, torque -2.
    let t = frame(0x181, &[0x37, 0x12, 0x45, 0x23, 0x01, 0x00, 0xFE, 0xFF]);
    assert_eq!(
        pdo::decode_tpdo1(&t, FeedbackLayout::Torque),
        Some((
            n1(),
            Tpdo1 {
                statusword: 0x1237,
                position: 0x12345,
                torque: Some(-2)
            }
        ))
    );
    let v = frame(0x181, &[0x37, 0x02, 0xFF, 0xFF, 0xFF, 0xFF]);
    assert_eq!(
        pdo::decode_tpdo1(&v, FeedbackLayout::Velocity)
            .unwrap()
            .1
            .position,
        -1
    );
    assert_eq!(
        pdo::decode_tpdo2_velocity(&frame(0x281, &[0x00, 0x10, 0, 0])),
        Some((n1(), 4096))
    );
}

#[test]
fn emcy_nmt_heartbeat_vectors() {
    let e = Emergency::decode(&frame(0x081, &[0x10, 0x23, 0x02, 0, 0, 0, 0, 0])).unwrap();
    assert_eq!(e.node, n1());
    assert_eq!(e.code, 0x2310);
    assert_eq!(e.description(), "continuous over-current");
    let s = NmtCommand::Start.frame(Some(n1()));
    assert_eq!((s.id(), s.data()), (0x000, &[0x01, 0x01][..]));
    let r = NmtCommand::ResetCommunication.frame(Some(n1()));
    assert_eq!(r.data(), &[0x82, 0x01]);
    assert_eq!(NmtCommand::Stop.frame(None).data(), &[0x02, 0x00]);
    assert_eq!(
        NmtCommand::EnterPreOperational.frame(None).data(),
        &[0x80, 0x00]
    );
    assert_eq!(NmtCommand::ResetNode.frame(None).data(), &[0x81, 0x00]);
    let op = frame(0x701, &[0x05]);
    assert_eq!(heartbeat_frame(n1(), NmtState::Operational), op);
    assert_eq!(decode_heartbeat(&op), Some((n1(), NmtState::Operational)));
    let boot = frame(0x701, &[0x00]);
    assert_eq!(heartbeat_frame(n1(), NmtState::BootUp), boot);
    assert_eq!(decode_heartbeat(&boot), Some((n1(), NmtState::BootUp)));
}

#[test]
fn cannelloni_vectors_both_directions() {
    let frames = [
        frame(0x601, &[0x2F, 0x60, 0x60, 0x00, 0x0A, 0x00, 0x00, 0x00]),
        CanFrame::new_extended(0x18DA_F110, &[0x02, 0x10]).unwrap(),
        frame(0x080, &[]),
        BusError::BusOff.to_frame(),
    ];
    #[rustfmt::skip]
    let wire: Vec<u8> = vec![
        0x02, 0x00, 0x2A, 0x00, 0x04,
        0x00, 0x00, 0x06, 0x01, 0x08, 0x2F, 0x60, 0x60, 0x00, 0x0A, 0x00, 0x00, 0x00,
        0x98, 0xDA, 0xF1, 0x10, 0x02, 0x02, 0x10,
        0x00, 0x00, 0x00, 0x80, 0x00,
        0x20, 0x00, 0x00, 0x40, 0x08, 0, 0, 0, 0, 0, 0, 0, 0,
    ];
    let mut buf = [0u8; 256];
    let n = cannelloni::encode_packet(42, &frames, &mut buf).unwrap();
    assert_eq!(&buf[..n], &wire[..]);
    let (h, it) = cannelloni::decode_packet(&wire).unwrap();
    assert_eq!((h.version, h.op_code, h.seq, h.count), (2, 0, 42, 4));
    let back: Vec<CanFrame> = it.map(Result::unwrap).collect();
    assert_eq!(back, frames);
    assert!(back[1].is_extended());
    assert_eq!(BusError::from_frame(&back[3]), Some(BusError::BusOff));
    // Count is big-endian: 0x0102 frames announced, packet truncated.
    let (h, mut it) = cannelloni::decode_packet(&[2, 0, 0, 0x01, 0x02]).unwrap();
    assert_eq!(h.count, 258);
    assert!(matches!(
        it.next(),
        Some(Err(cannelloni::CannelloniError::Truncated { index: 0 }))
    ));
}
