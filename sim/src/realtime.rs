//! Real-time scheduling: the wire layer's (`morphlink_wire::realtime`),
//! shared with `morphlink serve`; kept under this path for its callers.
pub use morphlink_wire::realtime::*;
