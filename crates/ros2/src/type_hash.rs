//! RIHS01 type hashes (REP 2011) computed as `rosidl_generator_type_description` does.
//!
//! The hashed text is the JSON of a `type_description_interfaces/msg/TypeDescription`: the type
//! itself and every type it references (transitively), the referenced ones sorted by name;
//! each field with its `type_id`, `capacity`, `string_capacity` and `nested_type_name`.
//! Default values, constants and comments are not part of it. Python writes it with
//! `json.dumps(..., separators=(', ', ': '), ensure_ascii=True)` and the keys in this order:
//!
//! ```text
//! {"type_description": {"type_name": "std_msgs/msg/String", "fields": [{"name": "data",
//! "type": {"type_id": 17, "capacity": 0, "string_capacity": 0, "nested_type_name": ""}}]},
//! "referenced_type_descriptions": []}
//! ```
//!
//! (one line). The hash is `RIHS01_` and the lowercase hex SHA-256 of those UTF-8 bytes.
//! The descriptions below are static: the tests check them against hashes that ROS 2's own
//! generator printed into public generated code (`docs/ros2.md` names the files) and, for our
//! own messages, against the `.msg` files in `ros2/contactd_msgs/msg/`.

use sha2::{Digest, Sha256};

/// `type_description_interfaces/msg/FieldType` ids.
pub mod field_type {
    /// A nested message.
    pub const NESTED_TYPE: u8 = 1;
    /// `int8`.
    pub const INT8: u8 = 2;
    /// `uint8`.
    pub const UINT8: u8 = 3;
    /// `int16`.
    pub const INT16: u8 = 4;
    /// `uint16`.
    pub const UINT16: u8 = 5;
    /// `int32`.
    pub const INT32: u8 = 6;
    /// `uint32`.
    pub const UINT32: u8 = 7;
    /// `int64`.
    pub const INT64: u8 = 8;
    /// `uint64`.
    pub const UINT64: u8 = 9;
    /// `float32`.
    pub const FLOAT: u8 = 10;
    /// `float64`.
    pub const DOUBLE: u8 = 11;
    /// `char` (IDL char; the `.msg` `char` is `uint8`).
    pub const CHAR: u8 = 13;
    /// `bool`.
    pub const BOOLEAN: u8 = 15;
    /// `byte` (IDL octet).
    pub const BYTE: u8 = 16;
    /// `string`.
    pub const STRING: u8 = 17;
    /// Added to an element type for a fixed-size array `T[N]`.
    pub const ARRAY: u8 = 48;
    /// Added for a bounded sequence `T[<=N]`.
    pub const BOUNDED_SEQUENCE: u8 = 96;
    /// Added for an unbounded sequence `T[]`.
    pub const UNBOUNDED_SEQUENCE: u8 = 144;
}

/// One field of a message as the type description has it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FieldDesc {
    /// Field name.
    pub name: &'static str,
    /// [`field_type`] id (element id plus the array/sequence offset).
    pub type_id: u8,
    /// Array size or sequence bound; 0 for none.
    pub capacity: u64,
    /// Bound of a bounded string; 0 for none.
    pub string_capacity: u64,
    /// The nested type of a [`field_type::NESTED_TYPE`] field (or array of it).
    pub nested: Option<&'static TypeDesc>,
}

impl FieldDesc {
    /// A primitive (or string) field, or an unbounded sequence of one with
    /// `type_id + UNBOUNDED_SEQUENCE`.
    pub const fn plain(name: &'static str, type_id: u8) -> FieldDesc {
        FieldDesc {
            name,
            type_id,
            capacity: 0,
            string_capacity: 0,
            nested: None,
        }
    }
    /// A nested message field.
    pub const fn nested(name: &'static str, ty: &'static TypeDesc) -> FieldDesc {
        FieldDesc {
            name,
            type_id: field_type::NESTED_TYPE,
            capacity: 0,
            string_capacity: 0,
            nested: Some(ty),
        }
    }
}

/// A message type: its full name (`pkg/msg/Name`) and fields in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TypeDesc {
    /// `pkg/msg/Name`.
    pub type_name: &'static str,
    /// The fields, in declaration order.
    pub fields: &'static [FieldDesc],
}

/// The JSON text that is hashed (see the module documentation).
pub fn hashed_json(ty: &TypeDesc) -> String {
    let mut refs: Vec<&TypeDesc> = Vec::new();
    collect(ty, &mut refs);
    refs.retain(|t| t.type_name != ty.type_name);
    refs.sort_by(|a, b| a.type_name.cmp(b.type_name));
    let mut s = String::with_capacity(1024);
    s.push_str("{\"type_description\": ");
    individual(ty, &mut s);
    s.push_str(", \"referenced_type_descriptions\": [");
    for (i, t) in refs.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        individual(t, &mut s);
    }
    s.push_str("]}");
    s
}

/// The SHA-256 of [`hashed_json`].
pub fn type_hash(ty: &TypeDesc) -> [u8; 32] {
    Sha256::digest(hashed_json(ty).as_bytes()).into()
}

/// `RIHS01_` and the lowercase hex of [`type_hash`], as `rosidl_stringify_type_hash` writes it.
pub fn rihs01(ty: &TypeDesc) -> String {
    let mut s = String::with_capacity(7 + 64);
    s.push_str("RIHS01_");
    for b in type_hash(ty) {
        s.push(char::from(b"0123456789abcdef"[usize::from(b >> 4)]));
        s.push(char::from(b"0123456789abcdef"[usize::from(b & 15)]));
    }
    s
}

fn collect<'a>(ty: &'a TypeDesc, out: &mut Vec<&'a TypeDesc>) {
    for f in ty.fields {
        if let Some(n) = f.nested
            && !out.iter().any(|t| t.type_name == n.type_name)
        {
            out.push(n);
            collect(n, out);
        }
    }
}

fn individual(ty: &TypeDesc, s: &mut String) {
    s.push_str("{\"type_name\": ");
    json_str(ty.type_name, s);
    s.push_str(", \"fields\": [");
    for (i, f) in ty.fields.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        s.push_str("{\"name\": ");
        json_str(f.name, s);
        s.push_str(", \"type\": {\"type_id\": ");
        s.push_str(&f.type_id.to_string());
        s.push_str(", \"capacity\": ");
        s.push_str(&f.capacity.to_string());
        s.push_str(", \"string_capacity\": ");
        s.push_str(&f.string_capacity.to_string());
        s.push_str(", \"nested_type_name\": ");
        json_str(f.nested.map_or("", |n| n.type_name), s);
        s.push_str("}}");
    }
    s.push_str("]}");
}

/// A JSON string as Python's `json.dumps(ensure_ascii=True)` writes it.
fn json_str(v: &str, s: &mut String) {
    s.push('"');
    for c in v.chars() {
        match c {
            '"' => s.push_str("\\\""),
            '\\' => s.push_str("\\\\"),
            '\n' => s.push_str("\\n"),
            '\r' => s.push_str("\\r"),
            '\t' => s.push_str("\\t"),
            '\u{08}' => s.push_str("\\b"),
            '\u{0c}' => s.push_str("\\f"),
            c if c.is_ascii() && !c.is_ascii_control() => s.push(c),
            c => {
                let mut units = [0u16; 2];
                for u in c.encode_utf16(&mut units) {
                    s.push_str(&format!("\\u{u:04x}"));
                }
            }
        }
    }
    s.push('"');
}

use field_type::{BOOLEAN, DOUBLE, FLOAT, INT32, STRING, UINT8, UINT16, UINT32, UINT64};
const SEQ: u8 = field_type::UNBOUNDED_SEQUENCE;

/// `builtin_interfaces/msg/Time`.
pub static TIME: TypeDesc = TypeDesc {
    type_name: "builtin_interfaces/msg/Time",
    fields: &[
        FieldDesc::plain("sec", INT32),
        FieldDesc::plain("nanosec", UINT32),
    ],
};

/// `std_msgs/msg/Header`.
pub static HEADER: TypeDesc = TypeDesc {
    type_name: "std_msgs/msg/Header",
    fields: &[
        FieldDesc::nested("stamp", &TIME),
        FieldDesc::plain("frame_id", STRING),
    ],
};

/// `std_msgs/msg/String` (only for checking the hash code against a published hash).
pub static STD_STRING: TypeDesc = TypeDesc {
    type_name: "std_msgs/msg/String",
    fields: &[FieldDesc::plain("data", STRING)],
};

/// `geometry_msgs/msg/Vector3`.
pub static VECTOR3: TypeDesc = TypeDesc {
    type_name: "geometry_msgs/msg/Vector3",
    fields: &[
        FieldDesc::plain("x", DOUBLE),
        FieldDesc::plain("y", DOUBLE),
        FieldDesc::plain("z", DOUBLE),
    ],
};

/// `geometry_msgs/msg/Wrench`.
pub static WRENCH: TypeDesc = TypeDesc {
    type_name: "geometry_msgs/msg/Wrench",
    fields: &[
        FieldDesc::nested("force", &VECTOR3),
        FieldDesc::nested("torque", &VECTOR3),
    ],
};

/// `geometry_msgs/msg/WrenchStamped`.
pub static WRENCH_STAMPED: TypeDesc = TypeDesc {
    type_name: "geometry_msgs/msg/WrenchStamped",
    fields: &[
        FieldDesc::nested("header", &HEADER),
        FieldDesc::nested("wrench", &WRENCH),
    ],
};

/// `contactd_msgs/msg/ContactState` (`ros2/contactd_msgs/msg/ContactState.msg`).
pub static CONTACT_STATE: TypeDesc = TypeDesc {
    type_name: "contactd_msgs/msg/ContactState",
    fields: &[
        FieldDesc::nested("header", &HEADER),
        FieldDesc::plain("seq", UINT64),
        FieldDesc::plain("fri_seq", UINT16),
        FieldDesc::plain("fri_state", UINT8),
        FieldDesc::plain("fri_quality", UINT8),
        FieldDesc::plain("fri_timestamp", FLOAT),
        FieldDesc::plain("flags", UINT32),
        FieldDesc::plain("valid", BOOLEAN),
        FieldDesc::plain("unknown", BOOLEAN),
        FieldDesc::plain("decision", UINT8),
        FieldDesc::plain("decision_filtered", UINT8),
        FieldDesc::plain("margin", DOUBLE),
        FieldDesc::plain("margin_filtered", DOUBLE),
        FieldDesc::plain("novelty", DOUBLE),
        FieldDesc::plain("phase", STRING),
        FieldDesc::plain("phase_filtered", STRING),
        FieldDesc::plain("phases", STRING + SEQ),
        FieldDesc::plain("log_likelihood", DOUBLE + SEQ),
        FieldDesc::plain("posterior", DOUBLE + SEQ),
        FieldDesc::plain("posterior_filtered", DOUBLE + SEQ),
        FieldDesc::nested("wrench", &WRENCH),
    ],
};

/// `contactd_msgs/msg/ClassifierOutput` (`ros2/contactd_msgs/msg/ClassifierOutput.msg`; the
/// recording type of `docs/recording-format.md`).
pub static CLASSIFIER_OUTPUT: TypeDesc = TypeDesc {
    type_name: "contactd_msgs/msg/ClassifierOutput",
    fields: &[
        FieldDesc::nested("stamp", &TIME),
        FieldDesc::plain("phase_index", UINT8),
        FieldDesc::plain("phase_filtered_index", UINT8),
        FieldDesc::plain("confidence", FLOAT),
        FieldDesc::plain("flags", UINT32),
        FieldDesc::plain("log_likelihood", FLOAT + SEQ),
        FieldDesc::plain("posterior", FLOAT + SEQ),
        FieldDesc::plain("posterior_filtered", FLOAT + SEQ),
    ],
};

#[cfg(test)]
mod tests {
    use super::*;

    // Published RIHS01 hashes, copied from ROS 2's own generated code (rosidl_generator_c
    // `*__description.c` / `*__struct.h`); docs/ros2.md names the repositories and paths.
    const PUBLISHED: [(&TypeDesc, &str); 6] = [
        (
            &STD_STRING,
            "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
        ),
        (
            &TIME,
            "RIHS01_b106235e25a4c5ed35098aa0a61a3ee9c9b18d197f398b0e4206cea9acf9c197",
        ),
        (
            &HEADER,
            "RIHS01_f49fb3ae2cf070f793645ff749683ac6b06203e41c891e17701b1cb597ce6a01",
        ),
        (
            &VECTOR3,
            "RIHS01_cc12fe83e4c02719f1ce8070bfd14aecd40f75a96696a67a2a1f37f7dbb0765d",
        ),
        (
            &WRENCH,
            "RIHS01_018e8519d57c16adbe97c9fe1460ef21fec7e31bc541de3d653a35895677ce52",
        ),
        (
            &WRENCH_STAMPED,
            "RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77",
        ),
    ];

    #[test]
    fn standard_types_match_the_hashes_ros2_published() {
        for (ty, want) in PUBLISHED {
            assert_eq!(rihs01(ty), want, "{}", ty.type_name);
        }
    }

    #[test]
    fn json_has_the_generator_layout() {
        assert_eq!(
            hashed_json(&STD_STRING),
            "{\"type_description\": {\"type_name\": \"std_msgs/msg/String\", \"fields\": \
             [{\"name\": \"data\", \"type\": {\"type_id\": 17, \"capacity\": 0, \
             \"string_capacity\": 0, \"nested_type_name\": \"\"}}]}, \
             \"referenced_type_descriptions\": []}"
        );
        // Referenced types are listed once, sorted by name.
        let j = hashed_json(&WRENCH_STAMPED);
        let order: Vec<usize> = [
            "\"type_name\": \"builtin_interfaces/msg/Time\"",
            "\"type_name\": \"geometry_msgs/msg/Vector3\"",
            "\"type_name\": \"geometry_msgs/msg/Wrench\"",
            "\"type_name\": \"std_msgs/msg/Header\"",
        ]
        .iter()
        .map(|k| {
            assert_eq!(j.matches(k).count(), 1, "{k}");
            j.find(k).unwrap()
        })
        .collect();
        assert!(order.windows(2).all(|w| w[0] < w[1]));
    }

    #[test]
    fn json_strings_escape_like_python() {
        let mut s = String::new();
        json_str("a\"b\\c\u{e9}\u{1F600}\n", &mut s);
        assert_eq!(s, "\"a\\\"b\\\\c\\u00e9\\ud83d\\ude00\\n\"");
    }
    /// `(name, type_id, nested type name)` of every field of a `.msg` text (constants skipped).
    fn msg_fields(text: &str) -> Vec<(String, u8, String)> {
        let mut out = Vec::new();
        for line in text.lines() {
            let line = line.split('#').next().unwrap().trim();
            if line.is_empty() || line.contains('=') {
                continue;
            }
            let (ty, name) = line.split_once(' ').unwrap();
            let (base, seq) = match ty.strip_suffix("[]") {
                Some(b) => (b, SEQ),
                None => (ty, 0),
            };
            let (id, nested) = match base {
                "bool" => (BOOLEAN, String::new()),
                "uint8" => (UINT8, String::new()),
                "uint16" => (UINT16, String::new()),
                "uint32" => (UINT32, String::new()),
                "uint64" => (UINT64, String::new()),
                "float32" => (FLOAT, String::new()),
                "float64" => (DOUBLE, String::new()),
                "string" => (STRING, String::new()),
                n => {
                    let (pkg, t) = n.split_once('/').unwrap();
                    (field_type::NESTED_TYPE, format!("{pkg}/msg/{t}"))
                }
            };
            out.push((name.trim().to_string(), id + seq, nested));
        }
        out
    }

    #[test]
    fn descriptions_match_the_msg_files() {
        for (ty, text) in [
            (
                &CONTACT_STATE,
                include_str!("../../../ros2/contactd_msgs/msg/ContactState.msg"),
            ),
            (
                &CLASSIFIER_OUTPUT,
                include_str!("../../../ros2/contactd_msgs/msg/ClassifierOutput.msg"),
            ),
        ] {
            let want: Vec<(String, u8, String)> = ty
                .fields
                .iter()
                .map(|f| {
                    (
                        f.name.to_string(),
                        f.type_id,
                        f.nested.map_or(String::new(), |n| n.type_name.to_string()),
                    )
                })
                .collect();
            assert_eq!(msg_fields(text), want, "{}", ty.type_name);
        }
    }
}
