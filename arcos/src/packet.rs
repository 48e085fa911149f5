//! ARCOS framing: `FA FB <count> <id> <payload…> <chkHi> <chkLo>`.
//!
//! The encoder builds whole frames; the [`Decoder`] turns an arbitrary byte
//! stream (split reads, several packets per read, junk, corrupt frames) into
//! checked packets. On a bad candidate it resumes scanning at the byte after
//! the candidate's first `0xFA`, because `FA FB` can occur inside payloads.

/// First header byte.
pub const HEADER_0: u8 = 0xFA;
/// Second header byte.
pub const HEADER_1: u8 = 0xFB;
/// Smallest legal count: an id byte plus the two checksum bytes.
pub const MIN_COUNT: u8 = 3;
/// Largest count accepted on receive (the ARCOS manual's table maximum).
pub const MAX_COUNT: u8 = 249;
/// Largest frame we send: every firmware generation accepts 200 bytes.
pub const MAX_SEND_FRAME: usize = 200;

/// The ARCOS checksum over `data` (id byte through last payload byte):
/// big-endian byte pairs summed mod 2^16, an odd last byte XORed into the low byte.
pub fn checksum(data: &[u8]) -> u16 {
    let mut sum: u16 = 0;
    let mut pairs = data.chunks_exact(2);
    for pair in &mut pairs {
        sum = sum.wrapping_add(u16::from_be_bytes([pair[0], pair[1]]));
    }
    if let [last] = pairs.remainder() {
        sum ^= u16::from(*last);
    }
    sum
}

/// Why a frame could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// The frame would exceed [`MAX_SEND_FRAME`].
    #[error("ARCOS frame of {len} bytes exceeds the {MAX_SEND_FRAME}-byte limit")]
    TooLong {
        /// Total frame length that was asked for.
        len: usize,
    },
}

/// Builds one frame with `id` (command number or packet type) and `payload`.
pub fn encode_frame(id: u8, payload: &[u8]) -> Result<Vec<u8>, EncodeError> {
    let len = payload.len() + 6;
    if len > MAX_SEND_FRAME {
        return Err(EncodeError::TooLong { len });
    }
    let mut frame = Vec::with_capacity(len);
    frame.extend_from_slice(&[HEADER_0, HEADER_1]);
    // len <= 200, so the count (payload + id + checksum) fits a byte.
    frame.push(u8::try_from(payload.len() + 3).map_err(|_| EncodeError::TooLong { len })?);
    frame.push(id);
    frame.extend_from_slice(payload);
    let sum = checksum(&frame[3..]);
    frame.extend_from_slice(&sum.to_be_bytes());
    Ok(frame)
}

/// One checked packet: its id byte and the payload between id and checksum.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Packet {
    /// Command number (client to robot) or packet type (robot to client).
    pub id: u8,
    /// Bytes after the id, checksum excluded.
    pub payload: Vec<u8>,
}

impl Packet {
    /// The frame that carries this packet.
    pub fn to_frame(&self) -> Result<Vec<u8>, EncodeError> {
        encode_frame(self.id, &self.payload)
    }
}

/// What the decoder threw away, for link-quality counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Frames with good checksums.
    pub packets: u64,
    /// Candidate frames rejected for a bad checksum.
    pub bad_checksums: u64,
    /// Candidate frames rejected for an impossible count byte.
    pub bad_counts: u64,
    /// Bytes skipped while hunting for a header.
    pub junk_bytes: u64,
}

/// Streaming frame decoder with resynchronisation.
#[derive(Debug, Clone, Default)]
pub struct Decoder {
    buf: Vec<u8>,
    stats: DecodeStats,
}

impl Decoder {
    /// An empty decoder.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends bytes just read from the link.
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// Counters since creation.
    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Bytes held waiting for the rest of a frame.
    pub fn pending(&self) -> usize {
        self.buf.len()
    }

    /// Drops buffered bytes (after an input flush on the link).
    pub fn clear(&mut self) {
        self.buf.clear();
    }

    /// The next complete, checked packet, or `None` until more bytes arrive.
    pub fn next_packet(&mut self) -> Option<Packet> {
        loop {
            let Some(start) = self.buf.iter().position(|&b| b == HEADER_0) else {
                self.stats.junk_bytes += self.buf.len() as u64;
                self.buf.clear();
                return None;
            };
            if start > 0 {
                self.stats.junk_bytes += start as u64;
                self.buf.drain(..start);
            }
            if self.buf.len() < 2 {
                return None;
            }
            if self.buf[1] != HEADER_1 {
                self.skip_candidate();
                continue;
            }
            if self.buf.len() < 3 {
                return None;
            }
            let count = self.buf[2];
            if !(MIN_COUNT..=MAX_COUNT).contains(&count) {
                self.stats.bad_counts += 1;
                self.skip_candidate();
                continue;
            }
            let total = 3 + count as usize;
            if self.buf.len() < total {
                return None;
            }
            let body = &self.buf[3..total - 2];
            let sent = u16::from_be_bytes([self.buf[total - 2], self.buf[total - 1]]);
            if checksum(body) != sent {
                self.stats.bad_checksums += 1;
                self.skip_candidate();
                continue;
            }
            let packet = Packet {
                id: body[0],
                payload: body[1..].to_vec(),
            };
            self.buf.drain(..total);
            self.stats.packets += 1;
            return Some(packet);
        }
    }

    /// Resumes the scan at the byte after the candidate's leading `0xFA`.
    fn skip_candidate(&mut self) {
        self.stats.junk_bytes += 1;
        self.buf.drain(..1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn hex(s: &str) -> Vec<u8> {
        s.split_whitespace()
            .map(|b| u8::from_str_radix(b, 16).unwrap())
            .collect()
    }

    #[test]
    fn checksum_worked_examples() {
        assert_eq!(checksum(&hex("04 3B 01 00")), 0x053B);
        assert_eq!(checksum(&hex("0B 3B C8 00")), 0xD33B);
        assert_eq!(checksum(&hex("2A 2B 04 54 45 53 54")), 0x7386);
        assert_eq!(checksum(&hex("01")), 0x0001);
    }

    #[test]
    fn tty2_string_frame_matches_ros_pioneer() {
        let frame = encode_frame(0x2A, &hex("2B 04 54 45 53 54")).unwrap();
        assert_eq!(frame, hex("FA FB 09 2A 2B 04 54 45 53 54 73 86"));
    }

    #[test]
    fn oversize_frame_is_refused() {
        assert!(matches!(
            encode_frame(0x2A, &[0; 195]),
            Err(EncodeError::TooLong { len: 201 })
        ));
        assert_eq!(encode_frame(0x2A, &[0; 194]).unwrap().len(), 200);
    }

    #[test]
    fn decodes_the_real_looking_sync2_reply() {
        let mut d = Decoder::new();
        d.push(&hex(
            "FA FB 1B 02 50 69 6F 6E 65 65 72 00 50 69 6F 6E 65 65 72 00 70 33 61 74 2D 73 68 00 98 92",
        ));
        let p = d.next_packet().unwrap();
        assert_eq!(p.id, 2);
        assert_eq!(&p.payload[..8], b"Pioneer\0");
        assert!(d.next_packet().is_none());
    }

    #[test]
    fn split_reads_and_coalesced_packets() {
        let a = encode_frame(0x0B, &hex("3B C8 00")).unwrap();
        let b = encode_frame(0x15, &hex("1B 1E 00")).unwrap();
        let stream: Vec<u8> = [a.clone(), b.clone()].concat();
        let mut d = Decoder::new();
        d.push(&stream[..4]);
        assert!(d.next_packet().is_none());
        d.push(&stream[4..]);
        assert_eq!(d.next_packet().unwrap().id, 0x0B);
        assert_eq!(d.next_packet().unwrap().id, 0x15);
        assert!(d.next_packet().is_none());
        assert_eq!(d.pending(), 0);
    }

    #[test]
    fn junk_and_bad_checksum_resync() {
        let good = encode_frame(0x00, &[]).unwrap();
        let mut bad = encode_frame(0x0B, &hex("3B C8 00")).unwrap();
        let last = bad.len() - 1;
        bad[last] ^= 0x40;
        let mut stream = b"WMS2\r".to_vec();
        stream.extend_from_slice(&[0xFA, 0xFA]); // FA FA FB: the second FA starts a frame
        stream.extend_from_slice(&good[1..]);
        stream.extend_from_slice(&bad);
        stream.extend_from_slice(&good);
        let mut d = Decoder::new();
        d.push(&stream);
        assert_eq!(d.next_packet().unwrap().id, 0);
        assert_eq!(d.next_packet().unwrap().id, 0);
        assert!(d.next_packet().is_none());
        assert_eq!(d.stats().bad_checksums, 1);
        assert_eq!(d.stats().packets, 2);
    }

    #[test]
    fn header_inside_a_corrupt_frame_is_found() {
        // A corrupt frame whose payload contains a complete good frame: the
        // decoder must rescan from inside the failed candidate.
        let inner = encode_frame(0x1D, &[]).unwrap();
        let mut outer = vec![HEADER_0, HEADER_1, 3 + inner.len() as u8, 0x2A];
        outer.extend_from_slice(&inner);
        outer.extend_from_slice(&[0xDE, 0xAD]);
        let mut d = Decoder::new();
        d.push(&outer);
        assert_eq!(d.next_packet().unwrap().id, 0x1D);
    }

    #[test]
    fn impossible_counts_are_skipped() {
        let good = encode_frame(0x07, &[]).unwrap();
        let mut stream = vec![0xFA, 0xFB, 0x02, 0xFA, 0xFB, 0xFF];
        stream.extend_from_slice(&good);
        let mut d = Decoder::new();
        d.push(&stream);
        assert_eq!(d.next_packet().unwrap().id, 0x07);
        assert_eq!(d.stats().bad_counts, 2);
    }

    fn frames_strategy() -> impl Strategy<Value = Vec<(u8, Vec<u8>)>> {
        prop::collection::vec(
            (any::<u8>(), prop::collection::vec(any::<u8>(), 0..60)),
            1..12,
        )
    }

    /// The frame for a decoded packet, without the send-size limit.
    fn raw_frame(p: &Packet) -> Vec<u8> {
        let mut f = vec![HEADER_0, HEADER_1, (p.payload.len() + 3) as u8, p.id];
        f.extend_from_slice(&p.payload);
        let sum = checksum(&f[3..]);
        f.extend_from_slice(&sum.to_be_bytes());
        f
    }

    fn contains(hay: &[u8], needle: &[u8]) -> bool {
        hay.windows(needle.len()).any(|w| w == needle)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]

        // Arbitrary bytes in arbitrary pieces: no panic, bounded buffering, and
        // every packet returned was present verbatim in the input.
        #[test]
        fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2000),
                                       cuts in prop::collection::vec(1usize..64, 0..40)) {
            let mut d = Decoder::new();
            let mut rest = &bytes[..];
            let mut out = Vec::new();
            for cut in cuts {
                let n = cut.min(rest.len());
                d.push(&rest[..n]);
                rest = &rest[n..];
                while let Some(p) = d.next_packet() { out.push(p); }
            }
            d.push(rest);
            while let Some(p) = d.next_packet() { out.push(p); }
            prop_assert!(d.pending() < 3 + MAX_COUNT as usize);
            for p in &out {
                prop_assert!(contains(&bytes, &raw_frame(p)));
            }
        }

        // Valid frames separated by junk and split at random points all come
        // out, in order (junk is chosen without 0xFA so it cannot forge frames).
        #[test]
        fn frames_survive_junk_and_random_splits(
            frames in frames_strategy(),
            junk in prop::collection::vec(prop::collection::vec(0u8..0xFA, 0..8), 12),
            cuts in prop::collection::vec(1usize..40, 1..200),
        ) {
            let mut stream = Vec::new();
            for (i, (id, payload)) in frames.iter().enumerate() {
                stream.extend_from_slice(&junk[i]);
                stream.extend_from_slice(&encode_frame(*id, payload).unwrap());
            }
            let mut d = Decoder::new();
            let mut out = Vec::new();
            let mut rest = &stream[..];
            for cut in cuts.iter().cycle() {
                if rest.is_empty() { break; }
                let n = (*cut).min(rest.len());
                d.push(&rest[..n]);
                rest = &rest[n..];
                while let Some(p) = d.next_packet() { out.push((p.id, p.payload)); }
            }
            prop_assert_eq!(out, frames);
        }

        // Corrupted bytes lose only the frames they touch: every untouched
        // frame comes out, in order, once enough later bytes have arrived to
        // expose a candidate whose count byte was corrupted upwards.
        #[test]
        fn corruption_loses_only_touched_frames(
            frames in frames_strategy(),
            hits in prop::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 0..6),
        ) {
            let mut stream = Vec::new();
            let mut owner = Vec::new();
            for (i, (id, payload)) in frames.iter().enumerate() {
                let f = encode_frame(*id, payload).unwrap();
                owner.extend(std::iter::repeat_n(i, f.len()));
                stream.extend_from_slice(&f);
            }
            let mut touched = vec![false; frames.len()];
            for (idx, mask) in &hits {
                let i = idx.index(stream.len());
                stream[i] ^= mask;
                touched[owner[i]] = true;
            }
            let mut d = Decoder::new();
            d.push(&stream);
            d.push(&[0u8; 3 + MAX_COUNT as usize]);
            let mut out = Vec::new();
            while let Some(p) = d.next_packet() { out.push((p.id, p.payload)); }
            let mut it = out.iter();
            for (i, f) in frames.iter().enumerate() {
                if !touched[i] {
                    prop_assert!(it.any(|o| o == f), "untouched frame {} lost", i);
                }
            }
            // Anything else that came out is a corrupted frame whose checksum
            // still matched: at most one per hit.
            let foreign = out.iter().filter(|o| !frames.contains(o)).count();
            prop_assert!(foreign <= hits.len());
        }
    }
}
