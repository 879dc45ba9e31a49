//! The MAVLink edge: .tlog reading with resynchronisation, and VISION_POSITION_ESTIMATE encoding.

use hippo3d::companion::encode::{covariance, decoded_sigmas, vision_position_estimate, Autopilot, EncodeError};
use hippo3d::io::tlog::TlogReader;
use mavlink::dialects::ardupilotmega::{MavMessage, ATTITUDE_DATA, SCALED_PRESSURE2_DATA};
use mavlink::{MavHeader, MavlinkReader};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};

const T0: u64 = 1_780_000_000_000_000;

fn frame(seq: u8, message: &MavMessage) -> Vec<u8> {
    let mut f = Vec::new();
    mavlink::write_v2_msg(&mut f, MavHeader { system_id: 1, component_id: 1, sequence: seq }, message).unwrap();
    f
}

fn attitude(i: u32) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms: i * 20,
        roll: 0.01,
        pitch: -0.02,
        yaw: i as f32 * 0.001,
        ..Default::default()
    })
}

/// `n` records alternating ATTITUDE and SCALED_PRESSURE2, 20 ms apart; returns the bytes and each record's start.
fn tlog(n: u32) -> (Vec<u8>, Vec<usize>) {
    let mut bytes = Vec::new();
    let mut starts = Vec::new();
    for i in 0..n {
        starts.push(bytes.len());
        bytes.extend_from_slice(&(T0 + i as u64 * 20_000).to_be_bytes());
        let m = if i % 2 == 0 {
            attitude(i)
        } else {
            MavMessage::SCALED_PRESSURE2(SCALED_PRESSURE2_DATA {
                time_boot_ms: i * 20,
                press_abs: 1100.0 + i as f32,
                ..Default::default()
            })
        };
        bytes.extend_from_slice(&frame(i as u8, &m));
    }
    (bytes, starts)
}

#[test]
fn a_clean_tlog_reads_every_record_with_its_stamp() {
    let (bytes, _) = tlog(200);
    let mut reader = TlogReader::new(&bytes);
    let records: Vec<_> = reader.by_ref().collect();
    assert_eq!(records.len(), 200);
    assert_eq!(reader.corrupt_records, 0);
    for (i, r) in records.iter().enumerate() {
        assert_eq!(r.unix_us, T0 + i as u64 * 20_000);
        assert_eq!(r.header.sequence, i as u8);
    }
    assert_eq!(records[4].message, attitude(4));
}

#[test]
fn corrupt_and_truncated_tlogs_are_counted_and_never_panic() {
    let (mut bytes, starts) = tlog(100);
    // Flip a payload byte of record 10 (its CRC fails) and scramble the stamp of record 50.
    bytes[starts[10] + 8 + 12] ^= 0x5A;
    for b in &mut bytes[starts[50]..starts[50] + 8] {
        *b = 0xFF;
    }
    // Cut the last record in half.
    let cut = starts[99] + 12;
    bytes.truncate(cut);
    let mut reader = TlogReader::new(&bytes);
    let records: Vec<_> = reader.by_ref().collect();
    assert_eq!(records.len(), 100 - 3, "every other record survives");
    assert_eq!(reader.corrupt_records, 3, "two corrupt records and a truncated tail");
    assert!(records.windows(2).all(|w| w[0].unix_us < w[1].unix_us));
    // Garbage of every kind: no panic, nothing invented.
    let mut state = 0x1234_5678_9ABC_DEF0u64;
    let noise: Vec<u8> = (0..20_000)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 24) as u8
        })
        .collect();
    assert_eq!(TlogReader::new(&noise).count(), 0);
    assert_eq!(TlogReader::new(&[]).count(), 0);
    assert_eq!(TlogReader::new(&bytes[..5]).count(), 0);
}

fn pose() -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(12.5, -3.25, 7.0), UnitQuaternion::from_euler_angles(0.05, -0.02, 2.0))
}

#[test]
fn encoded_estimates_decode_back_to_the_same_values() {
    for autopilot in [Autopilot::ArduPilot, Autopilot::Px4] {
        let m = vision_position_estimate(123_456_789, &pose(), 0.8, 0.05, autopilot, 3).unwrap();
        let mut reader = MavlinkReader::new(std::io::Cursor::new(frame(0, &m)));
        let (_, back): (MavHeader, MavMessage) = reader.read_any_message().unwrap();
        let MavMessage::VISION_POSITION_ESTIMATE(v) = back else { panic!("not an estimate: {back:?}") };
        assert_eq!(v.usec, 123_456_789);
        assert_eq!((v.x, v.y, v.z), (12.5, -3.25, 7.0));
        assert!((v.roll - 0.05).abs() < 1e-6 && (v.pitch + 0.02).abs() < 1e-6 && (v.yaw - 2.0).abs() < 1e-6);
        assert_eq!(v.reset_counter, 3, "mav2 extensions carry reset_counter");
        let (p, a) = decoded_sigmas(autopilot, &v.covariance);
        assert!((p - 0.8).abs() < 1e-5 && (a - 0.05).abs() < 1e-5, "{autopilot:?} reads back σ {p}, {a}");
    }
}

#[test]
fn covariance_encodings_match_the_formulas() {
    let e = 1.7;
    let c = covariance(Autopilot::ArduPilot, e, 0.1).unwrap();
    let expected = ((e * e * e) / 3.0f64).sqrt() as f32;
    assert_eq!([c[0], c[6], c[11]], [expected; 3]);
    let pos_err = ((c[0] as f64).powi(2) + (c[6] as f64).powi(2) + (c[11] as f64).powi(2)).cbrt();
    assert!((pos_err - e).abs() < 1e-5, "ArduPilot's cbrt(c0² + c6² + c11²) = {pos_err}");
    let c = covariance(Autopilot::Px4, e, 0.1).unwrap();
    assert_eq!([c[0], c[6], c[11]], [(e * e) as f32; 3]);
    assert_eq!([c[15], c[18], c[20]], [0.01f32; 3]);
    let off_diagonal: Vec<usize> = (0..21).filter(|i| ![0, 6, 11, 15, 18, 20].contains(i)).collect();
    assert!(off_diagonal.iter().all(|&i| c[i] == 0.0));
}

#[test]
fn nothing_non_finite_is_ever_encoded() {
    let mut bad = pose();
    bad.translation.x = f64::NAN;
    assert_eq!(
        vision_position_estimate(1, &bad, 1.0, 0.1, Autopilot::ArduPilot, 1),
        Err(EncodeError::NonFinite("position"))
    );
    assert_eq!(
        vision_position_estimate(1, &pose(), f64::INFINITY, 0.1, Autopilot::Px4, 1),
        Err(EncodeError::NonFinite("position σ"))
    );
    assert_eq!(
        vision_position_estimate(1, &pose(), -1.0, 0.1, Autopilot::Px4, 1),
        Err(EncodeError::Negative("position σ"))
    );
    assert!(vision_position_estimate(0, &pose(), 1.0, 0.1, Autopilot::Px4, 1).is_err(), "usec 0 is never sent");
}
