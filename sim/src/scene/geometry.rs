//! Where things land in each eye: the test kit's exact pinhole projection
//! ([`sf_test_kit::geometry`]), re-exported where the scene's modules look
//! for it.

pub use sf_test_kit::geometry::*;
