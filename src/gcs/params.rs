//! Parameters: a typed table with a registration API, the MAVLink
//! parameter protocol over it (sans-IO), and persistence to a TOML file.
//!
//! Integer parameters travel as the float value of the integer (ArduPilot's
//! "C cast" encoding, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST), which
//! pymavlink and QGC both read without special handling.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mavlink::dialects::common::{
    MavMessage, MavParamError, MavParamType, MavSeverity, PARAM_ERROR_DATA, PARAM_VALUE_DATA,
};
use thiserror::Error;

use super::{char_array_text, Output, Remote, TextIds, TextSender};

/// Longest parameter name MAVLink carries.
pub const MAX_NAME_LEN: usize = 16;

/// A parameter's type on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParamKind {
    U8,
    I8,
    U16,
    I16,
    U32,
    I32,
    F32,
}

impl ParamKind {
    pub fn mav_type(self) -> MavParamType {
        match self {
            ParamKind::U8 => MavParamType::MAV_PARAM_TYPE_UINT8,
            ParamKind::I8 => MavParamType::MAV_PARAM_TYPE_INT8,
            ParamKind::U16 => MavParamType::MAV_PARAM_TYPE_UINT16,
            ParamKind::I16 => MavParamType::MAV_PARAM_TYPE_INT16,
            ParamKind::U32 => MavParamType::MAV_PARAM_TYPE_UINT32,
            ParamKind::I32 => MavParamType::MAV_PARAM_TYPE_INT32,
            ParamKind::F32 => MavParamType::MAV_PARAM_TYPE_REAL32,
        }
    }

    /// The values the type can hold.
    pub fn limits(self) -> (f64, f64) {
        match self {
            ParamKind::U8 => (0.0, u8::MAX as f64),
            ParamKind::I8 => (i8::MIN as f64, i8::MAX as f64),
            ParamKind::U16 => (0.0, u16::MAX as f64),
            ParamKind::I16 => (i16::MIN as f64, i16::MAX as f64),
            ParamKind::U32 => (0.0, u32::MAX as f64),
            ParamKind::I32 => (i32::MIN as f64, i32::MAX as f64),
            ParamKind::F32 => (f32::MIN as f64, f32::MAX as f64),
        }
    }

    pub fn is_integer(self) -> bool {
        self != ParamKind::F32
    }
}

/// An extra check on a value (beyond type and range): `Err(reason)` refuses.
pub type Validator = Arc<dyn Fn(f32) -> Result<(), String> + Send + Sync>;

/// How a parameter is declared.
#[derive(Clone)]
pub struct ParamSpec {
    pub name: String,
    pub kind: ParamKind,
    pub default: f32,
    pub min: f32,
    pub max: f32,
    pub description: String,
    pub validator: Option<Validator>,
}

impl fmt::Debug for ParamSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ParamSpec")
            .field("name", &self.name)
            .field("kind", &self.kind)
            .field("default", &self.default)
            .field("min", &self.min)
            .field("max", &self.max)
            .field("validator", &self.validator.is_some())
            .finish()
    }
}

impl ParamSpec {
    /// A parameter with the full range of its type.
    pub fn new(name: &str, kind: ParamKind, default: f32) -> Self {
        let (lo, hi) = kind.limits();
        Self {
            name: name.to_string(),
            kind,
            default,
            min: lo as f32,
            max: hi as f32,
            description: String::new(),
            validator: None,
        }
    }

    /// Restrict to `[min, max]`.
    pub fn range(mut self, min: f32, max: f32) -> Self {
        self.min = min;
        self.max = max;
        self
    }

    pub fn describe(mut self, text: &str) -> Self {
        self.description = text.to_string();
        self
    }

    /// Add a check beyond the range (e.g. "must be below MPC_HORIZON").
    pub fn validate_with(
        mut self,
        f: impl Fn(f32) -> Result<(), String> + Send + Sync + 'static,
    ) -> Self {
        self.validator = Some(Arc::new(f));
        self
    }

    /// Why `value` is not acceptable, if it is not.
    pub fn check(&self, value: f32) -> Result<(), ParamError> {
        let name = self.name.clone();
        if !value.is_finite() {
            return Err(ParamError::NotFinite { name, value });
        }
        if self.kind.is_integer() && value.fract() != 0.0 {
            return Err(ParamError::NotInteger { name, value });
        }
        if value < self.min || value > self.max {
            return Err(ParamError::OutOfRange {
                name,
                value,
                min: self.min,
                max: self.max,
            });
        }
        if let Some(v) = &self.validator {
            v(value).map_err(|reason| ParamError::Refused {
                name,
                value,
                reason,
            })?;
        }
        Ok(())
    }
}

#[derive(Debug, Error)]
pub enum ParamError {
    #[error("parameter name {0:?}: 1 to 16 characters of A-Z, a-z, 0-9 and _")]
    BadName(String),
    #[error("parameter {0} registered twice")]
    Duplicate(String),
    #[error("no parameter {0}")]
    Unknown(String),
    #[error("{name} = {value}: not a finite number")]
    NotFinite { name: String, value: f32 },
    #[error("{name} = {value}: must be a whole number")]
    NotInteger { name: String, value: f32 },
    #[error("{name} = {value}: outside [{min}, {max}]")]
    OutOfRange {
        name: String,
        value: f32,
        min: f32,
        max: f32,
    },
    #[error("{name} = {value}: {reason}")]
    Refused {
        name: String,
        value: f32,
        reason: String,
    },
    #[error("parameter {name}: default refused: {reason}")]
    BadDefault { name: String, reason: String },
    #[error("parameter file {path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("parameter file {path}: {reason}")]
    Format { path: String, reason: String },
}

#[derive(Debug, Clone)]
struct Entry {
    spec: ParamSpec,
    value: f32,
}

/// What loading a parameter file did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoadReport {
    /// Values taken from the file.
    pub applied: Vec<String>,
    /// Names in the file this table does not have (left alone).
    pub unknown: Vec<String>,
    /// Values the table refused (the parameter keeps its value): name, reason.
    pub refused: Vec<(String, String)>,
}

/// The parameters, in registration order (their MAVLink index).
#[derive(Debug, Clone, Default)]
pub struct ParamTable {
    entries: Vec<Entry>,
    by_name: HashMap<String, usize>,
}

fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_NAME_LEN
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
}

impl ParamTable {
    pub fn new() -> Self {
        Self::default()
    }

    /// Add a parameter at its default; returns its index.
    pub fn register(&mut self, spec: ParamSpec) -> Result<u16, ParamError> {
        if !valid_name(&spec.name) {
            return Err(ParamError::BadName(spec.name));
        }
        if self.by_name.contains_key(&spec.name) {
            return Err(ParamError::Duplicate(spec.name));
        }
        if self.entries.len() >= u16::MAX as usize {
            return Err(ParamError::BadName(spec.name));
        }
        spec.check(spec.default)
            .map_err(|e| ParamError::BadDefault {
                name: spec.name.clone(),
                reason: e.to_string(),
            })?;
        let idx = self.entries.len();
        self.by_name.insert(spec.name.clone(), idx);
        self.entries.push(Entry {
            value: spec.default,
            spec,
        });
        Ok(idx as u16)
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn index_of(&self, name: &str) -> Option<u16> {
        self.by_name.get(name).map(|i| *i as u16)
    }

    pub fn get(&self, name: &str) -> Option<f32> {
        self.by_name.get(name).map(|i| self.entries[*i].value)
    }

    /// Spec and value at an index.
    pub fn at(&self, index: u16) -> Option<(&ParamSpec, f32)> {
        self.entries.get(index as usize).map(|e| (&e.spec, e.value))
    }

    pub fn spec(&self, name: &str) -> Option<&ParamSpec> {
        self.by_name.get(name).map(|i| &self.entries[*i].spec)
    }

    /// Every parameter with its value, in index order.
    pub fn iter(&self) -> impl Iterator<Item = (&ParamSpec, f32)> {
        self.entries.iter().map(|e| (&e.spec, e.value))
    }

    /// Set a value after checking it; returns the old value.
    pub fn set(&mut self, name: &str, value: f32) -> Result<f32, ParamError> {
        let i = *self
            .by_name
            .get(name)
            .ok_or_else(|| ParamError::Unknown(name.to_string()))?;
        let e = &mut self.entries[i];
        e.spec.check(value)?;
        Ok(std::mem::replace(&mut e.value, value))
    }

    /// The table as TOML: `NAME = value` lines, in name order.
    pub fn to_toml(&self) -> String {
        let mut map = BTreeMap::new();
        for e in &self.entries {
            let v = if e.spec.kind.is_integer() {
                toml::Value::Integer(e.value as i64)
            } else {
                // Through f32's shortest decimal form, so 0.1 is written as
                // 0.1 and still reads back as the same f32.
                toml::Value::Float(e.value.to_string().parse().unwrap_or(e.value as f64))
            };
            map.insert(e.spec.name.clone(), v);
        }
        let mut s = String::from("# morphlink parameters (written on every accepted PARAM_SET)\n");
        s.push_str(&toml::to_string(&map).unwrap_or_default());
        s
    }

    /// Apply values from TOML text (see [`LoadReport`] for what is kept).
    pub fn apply_toml(&mut self, text: &str, path: &str) -> Result<LoadReport, ParamError> {
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ParamError::Format {
                path: path.to_string(),
                reason: e.to_string(),
            })?;
        let mut report = LoadReport::default();
        for (name, v) in table {
            let value = match v {
                toml::Value::Integer(i) => i as f32,
                toml::Value::Float(f) => f as f32,
                toml::Value::Boolean(b) => b as u8 as f32,
                other => {
                    report
                        .refused
                        .push((name, format!("not a number: {other}")));
                    continue;
                }
            };
            if !self.by_name.contains_key(&name) {
                report.unknown.push(name);
                continue;
            }
            match self.set(&name, value) {
                Ok(_) => report.applied.push(name),
                Err(e) => report.refused.push((name, e.to_string())),
            }
        }
        Ok(report)
    }

    /// Write the table to `path` (through a temporary file, so a crash
    /// never leaves half a file).
    pub fn save(&self, path: &Path) -> Result<(), ParamError> {
        let io = |source| ParamError::Io {
            path: path.display().to_string(),
            source,
        };
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, self.to_toml()).map_err(io)?;
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Read values from `path`. A missing file is not an error (the
    /// defaults stand and an empty report is returned).
    pub fn load(&mut self, path: &Path) -> Result<LoadReport, ParamError> {
        match std::fs::read_to_string(path) {
            Ok(text) => self.apply_toml(&text, &path.display().to_string()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(LoadReport::default()),
            Err(source) => Err(ParamError::Io {
                path: path.display().to_string(),
                source,
            }),
        }
    }
}

/// What the parameter protocol reports to the service.
#[derive(Debug, Clone, PartialEq)]
pub enum ParamEvent {
    /// A PARAM_SET was accepted (and saved, if a file is set).
    Changed { name: String, value: f32 },
    /// A PARAM_SET was refused; the old value was sent back.
    Refused {
        from: Remote,
        name: String,
        value: f32,
        reason: String,
    },
    /// The value changed but the file could not be written.
    SaveFailed { reason: String },
}

/// The parameter protocol, vehicle side.
#[derive(Debug, Clone)]
pub struct ParamProtocol {
    table: ParamTable,
    system_id: u8,
    component_id: u8,
    store: Option<PathBuf>,
    texts: TextIds,
}

impl ParamProtocol {
    pub fn new(table: ParamTable, system_id: u8, component_id: u8) -> Self {
        Self {
            table,
            system_id,
            component_id,
            store: None,
            texts: TextIds::new(TextSender::Params),
        }
    }

    /// Load values from `path` now and save there on every accepted set.
    pub fn with_store(mut self, path: &Path) -> Result<(Self, LoadReport), ParamError> {
        let report = self.table.load(path)?;
        self.store = Some(path.to_path_buf());
        Ok((self, report))
    }

    pub fn table(&self) -> &ParamTable {
        &self.table
    }

    pub fn get(&self, name: &str) -> Option<f32> {
        self.table.get(name)
    }

    fn for_us(&self, ts: u8, tc: u8) -> bool {
        (ts == self.system_id || ts == 0) && (tc == self.component_id || tc == 0)
    }

    /// PARAM_VALUE for the parameter at `index`.
    pub fn param_value(&self, index: u16) -> Option<MavMessage> {
        let (spec, value) = self.table.at(index)?;
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value,
            param_count: self.table.len() as u16,
            param_index: index,
            param_id: spec.name.as_str().into(),
            param_type: spec.kind.mav_type(),
        }))
    }

    fn not_found(&self, to: Remote, name: &str, index: i16) -> MavMessage {
        MavMessage::PARAM_ERROR(PARAM_ERROR_DATA {
            param_index: index,
            target_system: to.system_id,
            target_component: to.component_id,
            param_id: name.into(),
            error: MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST,
        })
    }

    /// A STATUSTEXT warning to `to`.
    fn tell(&mut self, out: &mut Output<ParamEvent>, to: Remote, text: &str) {
        for m in self.texts.text(MavSeverity::MAV_SEVERITY_WARNING, text) {
            out.push(to, m);
        }
    }

    /// Handle one received message.
    pub fn handle(&mut self, from: Remote, msg: &MavMessage) -> Output<ParamEvent> {
        let mut out = Output::new();
        match msg {
            MavMessage::PARAM_REQUEST_LIST(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                for i in 0..self.table.len() as u16 {
                    if let Some(m) = self.param_value(i) {
                        out.push(from, m);
                    }
                }
            }
            MavMessage::PARAM_REQUEST_READ(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                // Index -1 means "by name".
                let name = char_array_text(&d.param_id[..]);
                let index = if d.param_index >= 0 {
                    Some(d.param_index as u16).filter(|i| (*i as usize) < self.table.len())
                } else {
                    self.table.index_of(&name)
                };
                match index.and_then(|i| self.param_value(i)) {
                    Some(m) => out.push(from, m),
                    None => out.push(from, self.not_found(from, &name, d.param_index)),
                }
            }
            MavMessage::PARAM_SET(d) if self.for_us(d.target_system, d.target_component) => {
                let name = char_array_text(&d.param_id[..]);
                let Some(index) = self.table.index_of(&name) else {
                    // PARAM_ERROR is the protocol's answer; the text is for
                    // ground stations that do not know it yet.
                    out.push(from, self.not_found(from, &name, -1));
                    self.tell(
                        &mut out,
                        from,
                        &format!("PARAM_SET refused: no parameter {name:?}"),
                    );
                    return out;
                };
                let refusal = match self.table.set(&name, d.param_value) {
                    Ok(old) => {
                        if old != d.param_value {
                            if let Some(path) = &self.store {
                                if let Err(e) = self.table.save(path) {
                                    out.events.push(ParamEvent::SaveFailed {
                                        reason: e.to_string(),
                                    });
                                }
                            }
                        }
                        out.events.push(ParamEvent::Changed {
                            name,
                            value: d.param_value,
                        });
                        None
                    }
                    Err(e) => Some((name, e.to_string())),
                };
                // Always answer with the value now in force (the old one
                // after a refusal): that is how a GCS learns the outcome.
                if let Some(m) = self.param_value(index) {
                    out.push(from, m);
                }
                if let Some((name, reason)) = refusal {
                    self.tell(&mut out, from, &reason);
                    out.events.push(ParamEvent::Refused {
                        from,
                        name,
                        value: d.param_value,
                        reason,
                    });
                }
            }
            _ => {}
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::{LinkId, PeerId};
    use mavlink::dialects::common::{
        PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    };

    fn gcs() -> Remote {
        Remote {
            peer: PeerId {
                link: LinkId(0),
                index: 0,
            },
            system_id: 255,
            component_id: 190,
        }
    }

    fn sample() -> ParamTable {
        let mut t = ParamTable::new();
        t.register(
            ParamSpec::new("MPC_HORIZON", ParamKind::U16, 20.0)
                .range(5.0, 100.0)
                .describe("position MPC horizon, steps"),
        )
        .unwrap();
        t.register(ParamSpec::new("PLAN_W_SNAP", ParamKind::F32, 1.0).range(0.0, 1e6))
            .unwrap();
        t.register(
            ParamSpec::new("LINK_TIMEOUT", ParamKind::F32, 1.5)
                .range(0.1, 30.0)
                .validate_with(|v| {
                    if v < 0.5 {
                        Err("below the 0.5 s heartbeat period".into())
                    } else {
                        Ok(())
                    }
                }),
        )
        .unwrap();
        t.register(ParamSpec::new("OUT_MODE", ParamKind::U8, 0.0).range(0.0, 1.0))
            .unwrap();
        t
    }

    fn set(name: &str, value: f32) -> MavMessage {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    fn values(out: &Output<ParamEvent>) -> Vec<(String, f32, u16, u16)> {
        out.send
            .iter()
            .filter_map(|o| match &o.msg {
                MavMessage::PARAM_VALUE(v) => Some((
                    char_array_text(&v.param_id[..]),
                    v.param_value,
                    v.param_index,
                    v.param_count,
                )),
                _ => None,
            })
            .collect()
    }

    fn tmp(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("morphlink-params-{}-{name}", std::process::id()));
        let _ = std::fs::remove_file(&d);
        d
    }

    #[test]
    fn registration_refuses_bad_specs() {
        let mut t = sample();
        assert!(matches!(
            t.register(ParamSpec::new("MPC_HORIZON", ParamKind::F32, 1.0)),
            Err(ParamError::Duplicate(_))
        ));
        assert!(matches!(
            t.register(ParamSpec::new("A_NAME_TOO_LONG_17", ParamKind::F32, 1.0)),
            Err(ParamError::BadName(_))
        ));
        assert!(matches!(
            t.register(ParamSpec::new("HAS SPACE", ParamKind::F32, 1.0)),
            Err(ParamError::BadName(_))
        ));
        assert!(matches!(
            t.register(ParamSpec::new("BAD_DEF", ParamKind::F32, 5.0).range(0.0, 1.0)),
            Err(ParamError::BadDefault { .. })
        ));
        assert_eq!(t.len(), 4);
        assert_eq!(t.index_of("LINK_TIMEOUT"), Some(2));
    }

    #[test]
    fn request_list_streams_every_parameter_with_index_and_count() {
        let mut p = ParamProtocol::new(sample(), 1, 1);
        let out = p.handle(
            gcs(),
            &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 0,
            }),
        );
        let v = values(&out);
        assert_eq!(
            v,
            vec![
                ("MPC_HORIZON".into(), 20.0, 0, 4),
                ("PLAN_W_SNAP".into(), 1.0, 1, 4),
                ("LINK_TIMEOUT".into(), 1.5, 2, 4),
                ("OUT_MODE".into(), 0.0, 3, 4),
            ]
        );
        match &out.send[0].msg {
            MavMessage::PARAM_VALUE(pv) => {
                assert_eq!(pv.param_type, MavParamType::MAV_PARAM_TYPE_UINT16)
            }
            m => panic!("{m:?}"),
        }
        // Another vehicle's request: nothing.
        let out = p.handle(
            gcs(),
            &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: 9,
                target_component: 1,
            }),
        );
        assert!(out.is_empty());
    }

    #[test]
    fn request_read_by_name_and_by_index() {
        let mut p = ParamProtocol::new(sample(), 1, 1);
        let read = |name: &str, index: i16| {
            MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                param_index: index,
                target_system: 1,
                target_component: 1,
                param_id: name.into(),
            })
        };
        assert_eq!(
            values(&p.handle(gcs(), &read("LINK_TIMEOUT", -1))),
            vec![("LINK_TIMEOUT".into(), 1.5, 2, 4)]
        );
        assert_eq!(
            values(&p.handle(gcs(), &read("", 1))),
            vec![("PLAN_W_SNAP".into(), 1.0, 1, 4)]
        );
        let out = p.handle(gcs(), &read("NOPE", -1));
        assert!(matches!(
            out.send[0].msg,
            MavMessage::PARAM_ERROR(ref e) if e.error == MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST
        ));
        let out = p.handle(gcs(), &read("", 99));
        assert!(matches!(out.send[0].msg, MavMessage::PARAM_ERROR(_)));
    }

    #[test]
    fn set_of_an_unknown_name_gets_param_error_and_a_reason() {
        let mut p = ParamProtocol::new(sample(), 1, 1);
        let out = p.handle(gcs(), &set("NOPE", 1.0));
        assert!(matches!(
            out.send[0].msg,
            MavMessage::PARAM_ERROR(ref e) if e.error == MavParamError::MAV_PARAM_ERROR_DOES_NOT_EXIST
                && char_array_text(&e.param_id[..]) == "NOPE"
        ));
        let MavMessage::STATUSTEXT(t) = &out.send[1].msg else {
            panic!("{:?}", out.send)
        };
        assert_eq!(
            char_array_text(&t.text[..]),
            "PARAM_SET refused: no parameter \"NOPE\""
        );
        assert!(out.events.is_empty());
    }

    #[test]
    fn set_accepts_valid_and_refuses_with_the_old_value() {
        let mut p = ParamProtocol::new(sample(), 1, 1);
        let out = p.handle(gcs(), &set("MPC_HORIZON", 40.0));
        assert_eq!(values(&out), vec![("MPC_HORIZON".into(), 40.0, 0, 4)]);
        assert_eq!(
            out.events,
            vec![ParamEvent::Changed {
                name: "MPC_HORIZON".into(),
                value: 40.0
            }]
        );
        // Out of range, not whole, failing the validator, NaN: old value back.
        for (name, bad, old) in [
            ("MPC_HORIZON", 500.0, 40.0),
            ("MPC_HORIZON", 12.5, 40.0),
            ("LINK_TIMEOUT", 0.2, 1.5),
            ("PLAN_W_SNAP", f32::NAN, 1.0),
        ] {
            let out = p.handle(gcs(), &set(name, bad));
            let v = values(&out);
            assert_eq!(v.len(), 1);
            assert!(
                matches!(out.send[0].msg, MavMessage::PARAM_VALUE(_)),
                "the answer comes first"
            );
            assert_eq!((v[0].0.as_str(), v[0].1), (name, old), "{name} = {bad}");
            assert!(matches!(&out.events[..], [ParamEvent::Refused { .. }]));
            assert!(out
                .send
                .iter()
                .any(|o| matches!(o.msg, MavMessage::STATUSTEXT(_))));
        }
        let out = p.handle(gcs(), &set("LINK_TIMEOUT", 0.2));
        let [ParamEvent::Refused { reason, .. }] = &out.events[..] else {
            panic!()
        };
        assert!(reason.contains("heartbeat"), "{reason}");
        assert_eq!(p.get("LINK_TIMEOUT"), Some(1.5));
        // Unknown name: PARAM_ERROR, no PARAM_VALUE.
        let out = p.handle(gcs(), &set("NOPE", 1.0));
        assert!(values(&out).is_empty());
        assert!(matches!(out.send[0].msg, MavMessage::PARAM_ERROR(_)));
    }

    #[test]
    fn accepted_sets_persist_and_reload() {
        let path = tmp("persist.toml");
        let (mut p, report) = ParamProtocol::new(sample(), 1, 1)
            .with_store(&path)
            .unwrap();
        assert_eq!(report, LoadReport::default());
        p.handle(gcs(), &set("MPC_HORIZON", 33.0));
        p.handle(gcs(), &set("PLAN_W_SNAP", 0.1));
        p.handle(gcs(), &set("LINK_TIMEOUT", 0.2)); // refused: not saved
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("MPC_HORIZON = 33"), "{text}");
        assert!(text.contains("PLAN_W_SNAP = 0.1\n"), "{text}");
        let (p2, report) = ParamProtocol::new(sample(), 1, 1)
            .with_store(&path)
            .unwrap();
        assert_eq!(p2.get("MPC_HORIZON"), Some(33.0));
        assert_eq!(p2.get("PLAN_W_SNAP"), Some(0.1));
        assert_eq!(p2.get("LINK_TIMEOUT"), Some(1.5));
        assert_eq!(report.applied.len(), 4);
        std::fs::remove_file(&path).unwrap();
    }

    #[test]
    fn load_reports_unknown_and_refused_values() {
        let mut t = sample();
        let report = t
            .apply_toml(
                "MPC_HORIZON = 1000\nOLD_PARAM = 3\nOUT_MODE = 1\nPLAN_W_SNAP = \"x\"\n",
                "test",
            )
            .unwrap();
        assert_eq!(report.applied, vec!["OUT_MODE".to_string()]);
        assert_eq!(report.unknown, vec!["OLD_PARAM".to_string()]);
        assert_eq!(report.refused.len(), 2);
        assert_eq!(t.get("MPC_HORIZON"), Some(20.0));
        assert_eq!(t.get("OUT_MODE"), Some(1.0));
        assert!(matches!(
            t.apply_toml("not = = toml", "bad.toml"),
            Err(ParamError::Format { .. })
        ));
    }
}
