//! Alignment of a shape's eigenbasis to a reference template (paper §3.1).

pub mod checkpoint;
pub mod features;
