//! The parameter handler: a parameter file's text, then PARAM_SET /
//! PARAM_REQUEST_READ / PARAM_REQUEST_LIST with any name and value bits.
//! Every value in the table stays within its declared range and type.
#![no_main]

#[path = "common.rs"]
mod common;

use common::{remote, Bytes};
use libfuzzer_sys::fuzz_target;
use mavlink::dialects::common::{
    MavMessage, MavParamType, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
};
use morphlink::gcs::params::ParamProtocol;

fuzz_target!(|data: &[u8]| {
    let mut b = Bytes(data);
    let n = b.u8() as usize;
    let toml = String::from_utf8_lossy(b.take(n)).into_owned();
    let mut table = morphlink::service::params::table().unwrap();
    let _ = table.apply_toml(&toml, "fuzz.toml");
    let mut p = ParamProtocol::new(table, 1, 1);
    let names: Vec<String> = p.table().iter().map(|(s, _)| s.name.clone()).collect();
    while !b.is_empty() {
        let sel = b.u8();
        let from = remote(b.u8());
        let mut id = [0u8; 16];
        if sel & 0x40 == 0 {
            // A real name, to get past the lookup.
            let name = &names[b.u8() as usize % names.len()];
            id[..name.len()].copy_from_slice(name.as_bytes());
        } else {
            let raw = b.take(16);
            id[..raw.len()].copy_from_slice(raw);
        }
        let v = f32::from_bits(u32::from_le_bytes([b.u8(), b.u8(), b.u8(), b.u8()]));
        let msg = match sel % 3 {
            0 => MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: v,
                target_system: 1,
                target_component: 1,
                param_id: id.into(),
                param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
            }),
            1 => MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: v.to_bits() as i16,
                target_system: 1,
                target_component: 0,
                param_id: id.into(),
            }),
            _ => MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 1,
            }),
        };
        let _ = p.handle(from, &msg);
    }
    for (spec, value) in p.table().iter() {
        assert!(spec.check(value).is_ok(), "{} = {value}", spec.name);
    }
});
