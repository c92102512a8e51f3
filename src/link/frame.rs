//! MAVLink framing: the wire layer's framer (`morphlink_wire::frame`), kept
//! under this path for the code that names it here.
pub use morphlink_wire::frame::*;
