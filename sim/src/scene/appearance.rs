//! Person appearances: the test kit's table and loader
//! ([`sf_test_kit::appearance`]), re-exported where the scene's modules
//! look for them.

pub use sf_test_kit::appearance::*;
