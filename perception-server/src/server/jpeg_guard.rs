//! The size a stereo frame's JPEG claims, checked before it is decoded.
//!
//! libjpeg allocates for the frame header's claim before it finds the data
//! missing, so a few hundred bytes from the network could cost gigabytes on
//! the single perception worker. Only the configured camera size (the
//! rig's) is accepted; the claim is read by [`sf_shared::image_header`].

use sf_shared::geometry::PinholeRig;
use sf_shared::image_header::{check_jpeg_size, HeaderError, ImageSize};

use super::pipeline::FrameError;
use crate::fusion::View;

/// `Ok` when `jpeg`'s header claims exactly the rig's image size; else the
/// frame's error (`frames_wrong_size` for another size, `frames_bad_jpeg`
/// for a header that gives none), before any pixel is allocated.
pub fn check_view(
    jpeg: &[u8],
    view: View,
    sequence: u64,
    rig: &PinholeRig,
) -> Result<(), FrameError> {
    let expected = ImageSize {
        width_px: rig.width_px,
        height_px: rig.height_px,
    };
    match check_jpeg_size(jpeg, expected) {
        Ok(()) => Ok(()),
        Err(HeaderError::WrongSize { found, .. }) => Err(FrameError::WrongSize {
            view,
            sequence,
            width: i32::try_from(found.width_px).unwrap_or(i32::MAX),
            height: i32::try_from(found.height_px).unwrap_or(i32::MAX),
            rig_width: rig.width_px,
            rig_height: rig.height_px,
        }),
        Err(err) => Err(FrameError::BadJpeg {
            view,
            sequence,
            reason: format!("header: {err}"),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SOI then a baseline frame header claiming `width`x`height` (204
    /// bytes with the padding a crafted file carries).
    fn crafted(width: u16, height: u16) -> Vec<u8> {
        let mut bytes = vec![0xFF, 0xD8, 0xFF, 0xC0, 0x00, 0x11, 0x08];
        bytes.extend_from_slice(&height.to_be_bytes());
        bytes.extend_from_slice(&width.to_be_bytes());
        bytes.extend_from_slice(&[3, 1, 0x22, 0, 2, 0x11, 1, 3, 0x11, 1]);
        bytes.resize(204, 0);
        bytes
    }

    #[test]
    fn a_header_claiming_32000_squared_is_refused_as_wrong_size_before_decode() {
        let rig = PinholeRig::paper();
        let err = check_view(&crafted(32000, 32000), View::Left, 3, &rig).unwrap_err();
        assert!(
            matches!(
                err,
                FrameError::WrongSize {
                    width: 32000,
                    height: 32000,
                    ..
                }
            ),
            "{err}"
        );
        assert_eq!(err.counter(), "frames_wrong_size");
        let own = crafted(rig.width_px as u16, rig.height_px as u16);
        assert!(check_view(&own, View::Right, 3, &rig).is_ok());
        let err = check_view(b"not a jpeg", View::Right, 3, &rig).unwrap_err();
        assert_eq!(err.counter(), "frames_bad_jpeg");
    }
}
