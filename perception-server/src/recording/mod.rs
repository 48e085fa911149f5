//! Recordings of the bus: the format, its writer and its reader are the
//! `sf-recording` crate's ([`sf_recording`], conventions there), shared with
//! the simulation; what only the perception server does with a recording
//! lives here: replaying it through the pipeline ([`replay`]), comparing two
//! runs' estimates ([`compare`]) and the distance-time report ([`report`]).

pub mod compare;
pub mod replay;
pub mod report;

pub use sf_recording::{
    image_topic, is_view_topic, read, replay_topic, schema, template_attachment, write, Entry,
    McapWriter, RecordedEstimate, RecordedStatus, Recording, RecordingError, REPLAY_CHUNK,
};
