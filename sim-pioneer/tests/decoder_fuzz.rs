//! Bounded fuzzing in `cargo test` (the cargo-fuzz target in `fuzz/` runs the
//! same property unbounded): arbitrary bytes, in arbitrary pieces, through
//! every parser that reads robot or client input, and through the simulated
//! robot. Nothing may panic, buffers stay bounded, and a valid frame planted
//! after the noise is still found.

use std::time::Duration;

use proptest::prelude::*;
use sf_arcos::packet::MAX_COUNT;
use sf_arcos::{ClientCommand, Command, Decoder, RobotConfigPacket, RobotIdentity, Sip};
use sf_sim_pioneer::{SimConfig, SimRobot};

fn feed_everything(bytes: &[u8], cuts: &[usize]) -> (Decoder, usize) {
    let mut d = Decoder::new();
    let mut rest = bytes;
    let mut packets = 0;
    let mut consume = |d: &mut Decoder| {
        while let Some(p) = d.next_packet() {
            packets += 1;
            let _ = Sip::parse(&p);
            let _ = RobotConfigPacket::parse(&p);
            let _ = RobotIdentity::parse(&p.payload);
            let _ = ClientCommand::parse(&p).int();
        }
    };
    for &cut in cuts {
        let n = cut.min(rest.len());
        d.push(&rest[..n]);
        rest = &rest[n..];
        consume(&mut d);
    }
    d.push(rest);
    consume(&mut d);
    (d, packets)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(300))]

    #[test]
    fn parsers_survive_arbitrary_bytes(
        bytes in prop::collection::vec(any::<u8>(), 0..3000),
        cuts in prop::collection::vec(1usize..100, 0..50),
    ) {
        let (mut d, _) = feed_everything(&bytes, &cuts);
        prop_assert!(d.pending() < 3 + MAX_COUNT as usize);
        // The decoder is still in step: a frame after the noise comes out
        // once enough bytes follow to expose any half-read candidate.
        d.push(&[0u8; 3 + MAX_COUNT as usize]);
        while d.next_packet().is_some() {}
        d.push(&Command::Vel(123).to_frame());
        let p = d.next_packet();
        prop_assert_eq!(p.map(|p| (p.id, p.payload)), Some((11, vec![0x3B, 123, 0])));
    }

    #[test]
    fn framed_noise_survives_the_parsers(
        frames in prop::collection::vec((any::<u8>(), prop::collection::vec(any::<u8>(), 0..80)), 0..20),
    ) {
        // Noise with valid framing and checksums reaches the field parsers.
        let mut bytes = Vec::new();
        for (id, payload) in &frames {
            let id = if id % 3 == 0 { 0x32 } else { *id };
            bytes.extend(sf_arcos::encode_frame(id, payload).unwrap_or_default());
        }
        let (_, packets) = feed_everything(&bytes, &[]);
        prop_assert_eq!(packets, frames.len());
    }

    #[test]
    fn the_simulated_robot_survives_arbitrary_input(
        chunks in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..200), 0..30),
    ) {
        let mut robot = SimRobot::new(SimConfig::default());
        let mut t = Duration::ZERO;
        for c in [Command::Sync0, Command::Sync1, Command::Sync2, Command::Open, Command::Enable(true)] {
            robot.receive(t, &c.to_frame());
        }
        for chunk in &chunks {
            t += Duration::from_millis(30);
            robot.receive(t, chunk);
            let _ = robot.take_output();
        }
        robot.advance(t + Duration::from_secs(1));
        let s = robot.snapshot();
        prop_assert!(s.speed_mm_per_s.abs() <= 1200.0 && s.speed_mm_per_s.is_finite());
        prop_assert!(s.true_pose.x_m.is_finite() && s.true_pose.theta_rad.is_finite());
    }
}
