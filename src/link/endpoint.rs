//! Endpoint strings: the wire layer's parser (`morphlink_wire::endpoint`),
//! kept under this path for the code that names it here.
pub use morphlink_wire::endpoint::*;
