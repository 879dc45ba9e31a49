//! MAVLink 2 signing at the edge: with a key, only frames signed with it get through; unsigned, MAVLink 1 and
//! badly signed frames are refused whole and counted; what we send is signed and verifies with the same key.

use hippo3d::io::frames::{encode_v2, encode_v2_signed, FrameSplitter, Signing};
use mavlink::dialects::ardupilotmega::{MavMessage, ATTITUDE_DATA};
use mavlink::MavHeader;

const AUTOPILOT: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };

fn attitude(yaw: f32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA { time_boot_ms: 1000, yaw, ..Default::default() })
}

#[test]
fn only_frames_signed_with_our_key_get_through() {
    let key = Signing::key_from_text("correct horse battery staple");
    let ours = Signing::new(key, 0);
    let theirs = Signing::new(Signing::key_from_text("another passphrase"), 0);
    let mut bytes = Vec::new();
    bytes.extend(encode_v2_signed(AUTOPILOT, &attitude(0.1), Some(&ours)));
    bytes.extend(encode_v2(AUTOPILOT, &attitude(1.5))); // unsigned
    bytes.extend(encode_v2_signed(AUTOPILOT, &attitude(1.5), Some(&theirs))); // another key
    let mut v1 = Vec::new();
    mavlink::write_v1_msg(&mut v1, AUTOPILOT, &attitude(1.5)).unwrap();
    bytes.extend(v1);
    bytes.extend(encode_v2_signed(AUTOPILOT, &attitude(0.2), Some(&ours)));

    let mut splitter = FrameSplitter::with_signing(Some(Signing::new(key, 3)));
    let frames = splitter.push(&bytes);
    let yaws: Vec<f32> = frames
        .iter()
        .map(|(_, m)| match m {
            MavMessage::ATTITUDE(a) => a.yaw,
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(yaws, vec![0.1, 0.2]);
    assert_eq!(splitter.unsigned_refused, 2, "the unsigned v2 frame and the v1 frame");
    assert_eq!(splitter.bad_signatures, 1);
    assert_eq!(splitter.bad_frames, 0, "refused frames are skipped whole, not resynchronised over");

    // Without a key everything valid passes, signed or not.
    let mut open = FrameSplitter::new();
    assert_eq!(open.push(&bytes).len(), 5);
}

#[test]
fn a_replayed_signed_frame_is_refused() {
    let key = Signing::key_from_text("k");
    let ours = Signing::new(key, 0);
    let frame = encode_v2_signed(AUTOPILOT, &attitude(0.1), Some(&ours));
    let mut splitter = FrameSplitter::with_signing(Some(Signing::new(key, 0)));
    assert_eq!(splitter.push(&frame).len(), 1);
    assert_eq!(splitter.push(&frame).len(), 0, "the same timestamp again is a replay");
    assert_eq!(splitter.bad_signatures, 1);
}

#[test]
fn keys_are_hex_or_a_passphrase() {
    let hex = "00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff";
    let key = Signing::key_from_text(hex);
    assert_eq!(key[1], 0x11);
    assert_eq!(key[31], 0xff);
    // SHA-256("abc")
    assert_eq!(Signing::key_from_text("abc")[..4], [0xba, 0x78, 0x16, 0xbf]);
    let dir = std::env::temp_dir().join(format!("hippo3d-signing-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let empty = dir.join("empty.key");
    std::fs::write(&empty, "\n").unwrap();
    let error = Signing::key_from_file(&empty).unwrap_err().to_string();
    assert!(error.contains("empty"), "{error}");
    assert!(Signing::key_from_file(&dir.join("missing.key")).is_err());
}
