//! MAVLink framing: the SITL uses the wire layer's framer
//! (`morphlink_wire::frame`), the same one the service uses.
pub use morphlink_wire::frame::*;
