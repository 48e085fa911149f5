//! Arbitrary bytes, cut into arbitrary pieces, through the resyncing frame
//! decoder and every ARCOS field parser. The first input byte picks the cut
//! sizes. Nothing may panic and the decoder's buffer must stay bounded.
#![no_main]

use libfuzzer_sys::fuzz_target;

use sf_arcos::command::ClientCommand;
use sf_arcos::info::{RobotConfigPacket, RobotIdentity};
use sf_arcos::packet::{Decoder, MAX_COUNT};
use sf_arcos::sip::{ConvFactors, OdometryTracker, Sip};

fuzz_target!(|data: &[u8]| {
    let Some((&seed, bytes)) = data.split_first() else {
        return;
    };
    let step = usize::from(seed % 64) + 1;
    let mut decoder = Decoder::new();
    let mut odom = OdometryTracker::new();
    let conv = ConvFactors::with_dist(0.465);
    for piece in bytes.chunks(step) {
        decoder.push(piece);
        while let Some(p) = decoder.next_packet() {
            if let Ok(sip) = Sip::parse(&p) {
                let pose = odom.update(&sip, &conv);
                assert!(pose.x_mm.is_finite() && pose.theta_rad.is_finite());
                let _ = sip.to_frame();
            }
            let _ = RobotConfigPacket::parse(&p).map(|c| c.to_frame());
            let _ = RobotIdentity::parse(&p.payload);
            let _ = ClientCommand::parse(&p).int();
        }
        assert!(decoder.pending() < 3 + MAX_COUNT as usize);
    }
});
