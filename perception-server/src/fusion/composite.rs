//! Composited stereo pairs of known geometry, for accuracy tests and the
//! bench: the test kit's one compositor over a photo backdrop
//! ([`sf_test_kit::stereo`]), re-exported where the server's tests and
//! bench look for it. The crops come from the test kit's appearance table.

pub use sf_test_kit::stereo::{
    encode_jpeg, PersonCrop, Placement, Scene, BUS_BEIGE_COAT, BUS_BLACK_COAT,
};
