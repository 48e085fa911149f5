//! Image dimensions read from a file's header, before anything decodes it.
//!
//! A few hundred bytes of JPEG header can claim 32000x32000 pixels, and a
//! decoder (OpenCV's libjpeg) allocates for the claim before it finds out the
//! data is missing: ~3 GiB for a 204-byte file. Whoever decodes bytes from
//! outside reads the claim here first and refuses it: the perception server
//! accepts only the configured camera size, the command-line tools at most
//! [`MAX_IMAGE_PIXELS`].
//!
//! The JPEG walk is deliberately as strict as libjpeg is lenient: libjpeg
//! skips fill bytes (`FF FF ...`) before a marker, so a parser that does not
//! (the `imagesize` crate, for one) can be steered to a harmless frame header
//! further on while libjpeg reads the huge one. Here fill bytes are skipped
//! the same way, anything else between segments is refused, and the first
//! frame header (SOFn) is the one that counts, as for libjpeg.

/// Most pixels the command-line tools decode from one image (50 Mpx: a
/// 150 MB BGR image; camera photos are well below).
pub const MAX_IMAGE_PIXELS: u64 = 50_000_000;

/// Width and height as the header claims them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageSize {
    /// Columns, pixels.
    pub width_px: u32,
    /// Rows, pixels.
    pub height_px: u32,
}

impl ImageSize {
    /// Width times height.
    pub fn pixels(self) -> u64 {
        u64::from(self.width_px) * u64::from(self.height_px)
    }
}

impl std::fmt::Display for ImageSize {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}x{}", self.width_px, self.height_px)
    }
}

/// The file formats whose header is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    /// JPEG (`FF D8`).
    Jpeg,
    /// PNG (its 8-byte signature).
    Png,
}

/// Why a header gives no size to trust.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HeaderError {
    /// Neither a JPEG nor a PNG.
    #[error("not a JPEG or PNG image")]
    UnknownFormat,
    /// Ends before the frame header.
    #[error("{0:?} header truncated before the image size")]
    Truncated(ImageFormat),
    /// Bytes that are not a marker where one must be, a segment shorter
    /// than its own length field, or a scan or end before any frame header.
    #[error("{format:?} header malformed at byte {offset}: {reason}")]
    Malformed {
        /// The format.
        format: ImageFormat,
        /// Where, from the start.
        offset: usize,
        /// What was found.
        reason: &'static str,
    },
    /// A size other than the one accepted.
    #[error("header claims {found}, only {expected} is accepted")]
    WrongSize {
        /// The header's claim.
        found: ImageSize,
        /// The size accepted.
        expected: ImageSize,
    },
    /// More pixels than the bound.
    #[error("header claims {found} = {} pixels, more than the bound of {max_pixels}", found.pixels())]
    TooManyPixels {
        /// The header's claim.
        found: ImageSize,
        /// The bound.
        max_pixels: u64,
    },
}

const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1A, b'\n'];

/// The format and the size the header of `bytes` claims.
pub fn image_size(bytes: &[u8]) -> Result<(ImageFormat, ImageSize), HeaderError> {
    if bytes.starts_with(&[0xFF, 0xD8]) {
        jpeg_size(bytes).map(|size| (ImageFormat::Jpeg, size))
    } else if bytes.starts_with(&PNG_SIGNATURE) {
        png_size(bytes).map(|size| (ImageFormat::Png, size))
    } else {
        Err(HeaderError::UnknownFormat)
    }
}

/// The size of a JPEG whose claim must be exactly `expected` (a camera's).
pub fn check_jpeg_size(bytes: &[u8], expected: ImageSize) -> Result<(), HeaderError> {
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return Err(HeaderError::UnknownFormat);
    }
    let found = jpeg_size(bytes)?;
    if found != expected {
        return Err(HeaderError::WrongSize { found, expected });
    }
    Ok(())
}

/// The size of a JPEG or PNG whose claim is at most `max_pixels`.
pub fn check_pixel_bound(bytes: &[u8], max_pixels: u64) -> Result<ImageSize, HeaderError> {
    let (_, found) = image_size(bytes)?;
    if found.pixels() > max_pixels || found.pixels() == 0 {
        return Err(HeaderError::TooManyPixels { found, max_pixels });
    }
    Ok(found)
}

/// The size in the first frame header (SOF0..SOF15 but DHT, JPG, DAC) of a
/// JPEG stream, walking the marker segments from the SOI.
pub fn jpeg_size(bytes: &[u8]) -> Result<ImageSize, HeaderError> {
    let format = ImageFormat::Jpeg;
    let malformed = |offset, reason| HeaderError::Malformed {
        format,
        offset,
        reason,
    };
    let byte = |at: usize| bytes.get(at).copied().ok_or(HeaderError::Truncated(format));
    if !bytes.starts_with(&[0xFF, 0xD8]) {
        return Err(malformed(0, "no SOI marker"));
    }
    let mut at = 2;
    loop {
        if byte(at)? != 0xFF {
            return Err(malformed(at, "not a marker"));
        }
        // Fill bytes: libjpeg skips any number of FF before the marker code.
        while byte(at)? == 0xFF {
            at += 1;
        }
        let marker = byte(at)?;
        at += 1;
        match marker {
            0xC0..=0xCF if !matches!(marker, 0xC4 | 0xC8 | 0xCC) => {
                // Length (2), precision (1), height (2), width (2).
                let height = u16::from_be_bytes([byte(at + 3)?, byte(at + 4)?]);
                let width = u16::from_be_bytes([byte(at + 5)?, byte(at + 6)?]);
                return Ok(ImageSize {
                    width_px: u32::from(width),
                    height_px: u32::from(height),
                });
            }
            // Standalone markers carry no length.
            0x01 | 0xD0..=0xD7 => {}
            0xD8 => return Err(malformed(at - 1, "second SOI")),
            0xD9 => return Err(malformed(at - 1, "end of image before a frame header")),
            0xDA => return Err(malformed(at - 1, "scan before a frame header")),
            0x00 => return Err(malformed(at - 1, "stuffed zero where a marker must be")),
            _ => {
                let length = usize::from(u16::from_be_bytes([byte(at)?, byte(at + 1)?]));
                if length < 2 {
                    return Err(malformed(at, "segment length below 2"));
                }
                at += length;
            }
        }
    }
}

/// The size in a PNG's IHDR, which must be its first chunk.
pub fn png_size(bytes: &[u8]) -> Result<ImageSize, HeaderError> {
    let format = ImageFormat::Png;
    let header = bytes.get(8..24).ok_or(HeaderError::Truncated(format))?;
    if &header[4..8] != b"IHDR" {
        return Err(HeaderError::Malformed {
            format,
            offset: 12,
            reason: "first chunk is not IHDR",
        });
    }
    let word =
        |i: usize| u32::from_be_bytes([header[i], header[i + 1], header[i + 2], header[i + 3]]);
    Ok(ImageSize {
        width_px: word(8),
        height_px: word(12),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SOI, an APP0 segment, then a baseline frame header for `w`x`h`.
    fn jpeg_header(width: u16, height: u16) -> Vec<u8> {
        let mut bytes = vec![0xFF, 0xD8, 0xFF, 0xE0, 0x00, 0x10];
        bytes.extend_from_slice(b"JFIF\0\x01\x01\0\0\x01\0\x01\0\0");
        bytes.extend_from_slice(&[0xFF, 0xC0, 0x00, 0x11, 0x08]);
        bytes.extend_from_slice(&height.to_be_bytes());
        bytes.extend_from_slice(&width.to_be_bytes());
        bytes.extend_from_slice(&[3, 1, 0x22, 0, 2, 0x11, 1, 3, 0x11, 1]);
        bytes
    }

    const VGA: ImageSize = ImageSize {
        width_px: 640,
        height_px: 480,
    };

    #[test]
    fn a_crafted_header_claims_its_size_and_is_refused() {
        let big = jpeg_header(32000, 32000);
        assert_eq!(
            jpeg_size(&big),
            Ok(ImageSize {
                width_px: 32000,
                height_px: 32000
            })
        );
        assert!(matches!(
            check_jpeg_size(&big, VGA),
            Err(HeaderError::WrongSize { .. })
        ));
        assert!(matches!(
            check_pixel_bound(&big, MAX_IMAGE_PIXELS),
            Err(HeaderError::TooManyPixels { .. })
        ));
        assert_eq!(check_jpeg_size(&jpeg_header(640, 480), VGA), Ok(()));
        assert_eq!(check_jpeg_size(&jpeg_header(640, 480)[..29], VGA), Ok(()));
    }

    #[test]
    fn fill_bytes_do_not_steer_the_walk_past_the_frame_header() {
        // libjpeg reads `FF FF C0` as SOF0 (FF is fill); a walker that takes
        // FF as the marker code reads C0 00 as a length and skips it.
        let mut bytes = jpeg_header(32000, 32000);
        bytes.insert(20, 0xFF);
        assert_eq!(jpeg_size(&bytes).map(ImageSize::pixels), Ok(32000 * 32000));
    }

    #[test]
    fn junk_scans_and_truncations_are_refused() {
        let good = jpeg_header(640, 480);
        // The claim ends at byte 29 (APP0 to 20, SOF0 length, precision, size).
        for cut in 0..29 {
            assert!(jpeg_size(&good[..cut]).is_err(), "cut at {cut}");
        }
        let mut junk = good.clone();
        junk[20] = 0x00; // garbage where the SOF marker should start
        assert!(matches!(
            jpeg_size(&junk),
            Err(HeaderError::Malformed { .. })
        ));
        let scan_first = [0xFF, 0xD8, 0xFF, 0xDA, 0, 2];
        assert!(matches!(
            jpeg_size(&scan_first),
            Err(HeaderError::Malformed { .. })
        ));
        assert_eq!(image_size(b"GIF89a...."), Err(HeaderError::UnknownFormat));
        assert_eq!(
            check_jpeg_size(b"\x89PNG", VGA),
            Err(HeaderError::UnknownFormat)
        );
    }

    #[test]
    fn png_size_comes_from_ihdr() {
        let mut png = PNG_SIGNATURE.to_vec();
        png.extend_from_slice(&[0, 0, 0, 13]);
        png.extend_from_slice(b"IHDR");
        png.extend_from_slice(&100_000u32.to_be_bytes());
        png.extend_from_slice(&100_000u32.to_be_bytes());
        png.extend_from_slice(&[8, 2, 0, 0, 0]);
        assert_eq!(
            image_size(&png),
            Ok((
                ImageFormat::Png,
                ImageSize {
                    width_px: 100_000,
                    height_px: 100_000
                }
            ))
        );
        assert!(check_pixel_bound(&png, MAX_IMAGE_PIXELS).is_err());
        assert!(png_size(&png[..20]).is_err());
    }

    proptest::proptest! {
        #[test]
        fn random_bytes_never_panic(tail in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..256)) {
            let mut bytes = vec![0xFF, 0xD8];
            bytes.extend_from_slice(&tail);
            let _ = image_size(&bytes);
        }
    }
}
