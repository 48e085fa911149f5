//! What the two cameras see: the test kit's compositor
//! ([`sf_test_kit::render`]: backdrop, floor, people as cut-outs or
//! rectangles, lighting, noise), re-exported where the scene's modules look
//! for it.

pub use sf_test_kit::render::*;
