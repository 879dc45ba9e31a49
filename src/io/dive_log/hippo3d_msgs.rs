//! The dive log's own message types (`hippo3d.*`), protobuf-encoded with an explicit schema: each struct's prost
//! tags and the descriptor below are written together, and field numbers are never reused, so a log stays readable
//! as the types grow. Foxglove reads them through the descriptor carried in each MCAP schema record.

use std::sync::OnceLock;

use foxglove::bytes::BufMut;
use foxglove::{Encode, Schema};
use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

/// One MAVLink message in or out: the frame (re-encoded as MAVLink 2) and a decoded summary.
#[derive(Clone, PartialEq, Message)]
pub struct MavlinkFrame {
    /// The message's name (`ATTITUDE`).
    #[prost(string, tag = "1")]
    pub name: String,
    /// The message id.
    #[prost(uint32, tag = "2")]
    pub message_id: u32,
    /// The sender's system id.
    #[prost(uint32, tag = "3")]
    pub system_id: u32,
    /// The sender's component id.
    #[prost(uint32, tag = "4")]
    pub component_id: u32,
    /// The whole MAVLink 2 frame (header, payload, checksum).
    #[prost(bytes = "vec", tag = "5")]
    pub frame: Vec<u8>,
    /// When it was received or sent, UNIX µs on the inputs' clock (the batch's log time is its first frame's).
    #[prost(uint64, tag = "6")]
    pub timestamp_us: u64,
}

/// The MAVLink frames of one direction over one `flush_period_s`, in order: one MCAP message per batch saves each
/// frame's record header and message-index entry, which were most of `/mavlink/*`'s size.
#[derive(Clone, PartialEq, Message)]
pub struct MavlinkFrames {
    /// The frames, oldest first.
    #[prost(message, repeated, tag = "1")]
    pub frames: Vec<MavlinkFrame>,
}

/// A camera frame looked at: the template it matched or became, and the candidates weighed.
#[derive(Clone, PartialEq, Message)]
pub struct View {
    /// The template seen.
    #[prost(uint64, tag = "1")]
    pub template: u64,
    /// Similarity to it in [0, 1] (1 for a new template).
    #[prost(double, tag = "2")]
    pub score: f64,
    /// The image became a new template.
    #[prost(bool, tag = "3")]
    pub new_template: bool,
    /// Features found.
    #[prost(uint32, tag = "4")]
    pub features: u32,
    /// The best candidates, best similarity first.
    #[prost(message, repeated, tag = "5")]
    pub candidates: Vec<Candidate>,
    /// For a recognised template: the heading change from it was measured on the seabed.
    #[prost(bool, tag = "6")]
    pub heading_measured: bool,
    /// … and what it was: the body's heading now minus when the template was learned, degrees.
    #[prost(double, tag = "7")]
    pub heading_change_deg: f64,
    /// … and with the altitude, where the body is from where the template was taken: the offset was measured …
    #[prost(bool, tag = "8")]
    pub offset_measured: bool,
    /// … forward, in the level body frame then, metres …
    #[prost(double, tag = "9")]
    pub offset_forward_m: f64,
    /// … and to starboard, metres.
    #[prost(double, tag = "10")]
    pub offset_starboard_m: f64,
}

/// A template weighed for a view.
#[derive(Clone, Copy, PartialEq, Message)]
pub struct Candidate {
    /// The template.
    #[prost(uint64, tag = "1")]
    pub template: u64,
    /// Bag-of-words similarity in [0, 1].
    #[prost(float, tag = "2")]
    pub similarity: f32,
    /// Inliers of the geometric verification.
    #[prost(uint32, tag = "3")]
    pub inliers: u32,
}

/// What a pilot plots: the estimate's uncertainty, the map's size, recognitions and the DVL.
#[derive(Clone, Copy, PartialEq, Message)]
pub struct Status {
    /// One-sigma position uncertainty of the estimate, metres.
    #[prost(double, tag = "1")]
    pub position_sigma_m: f64,
    /// One-sigma yaw uncertainty, degrees.
    #[prost(double, tag = "2")]
    pub yaw_sigma_deg: f64,
    /// Experiences in the map.
    #[prost(uint32, tag = "3")]
    pub experiences: u32,
    /// Links between experiences (odometry and loop closures).
    #[prost(uint32, tag = "4")]
    pub links: u32,
    /// Loop closures so far.
    #[prost(uint32, tag = "5")]
    pub loop_closures: u32,
    /// View templates (local view cells).
    #[prost(uint32, tag = "6")]
    pub templates: u32,
    /// Camera views that recognised an earlier template, so far.
    #[prost(uint32, tag = "7")]
    pub recognitions: u32,
    /// The DVL gave odometry within `log.odometry_timeout_s`.
    #[prost(bool, tag = "8")]
    pub dvl_ok: bool,
    /// Seconds since the last odometry step (DVL velocity).
    #[prost(double, tag = "9")]
    pub odometry_age_s: f64,
    /// Distance from the estimate to dead reckoning, metres: the correction the map has made.
    #[prost(double, tag = "10")]
    pub dead_reckoning_difference_m: f64,
    /// Depth of the estimate, metres (positive down).
    #[prost(double, tag = "11")]
    pub depth_m: f64,
}

fn field(name: &str, number: i32, kind: Type, type_name: Option<&str>) -> FieldDescriptorProto {
    FieldDescriptorProto {
        name: Some(name.to_string()),
        number: Some(number),
        label: Some(Label::Optional as i32),
        r#type: Some(kind as i32),
        type_name: type_name.map(str::to_string),
        json_name: Some(json_name(name)),
        ..Default::default()
    }
}

fn repeated(mut f: FieldDescriptorProto) -> FieldDescriptorProto {
    f.label = Some(Label::Repeated as i32);
    f
}

/// protoc's JSON name: lower camel case.
fn json_name(name: &str) -> String {
    let mut out = String::new();
    let mut upper = false;
    for c in name.chars() {
        if c == '_' {
            upper = true;
        } else if upper {
            out.extend(c.to_uppercase());
            upper = false;
        } else {
            out.push(c);
        }
    }
    out
}

fn message(name: &str, fields: Vec<FieldDescriptorProto>) -> DescriptorProto {
    DescriptorProto { name: Some(name.to_string()), field: fields, ..Default::default() }
}

/// The descriptor set of `hippo3d/dive_log.proto`, the one file holding every `hippo3d.*` message.
pub fn descriptor_set() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let file = FileDescriptorProto {
            name: Some("hippo3d/dive_log.proto".to_string()),
            package: Some("hippo3d".to_string()),
            syntax: Some("proto3".to_string()),
            message_type: vec![
                message(
                    "MavlinkFrame",
                    vec![
                        field("name", 1, Type::String, None),
                        field("message_id", 2, Type::Uint32, None),
                        field("system_id", 3, Type::Uint32, None),
                        field("component_id", 4, Type::Uint32, None),
                        field("frame", 5, Type::Bytes, None),
                        field("timestamp_us", 6, Type::Uint64, None),
                    ],
                ),
                message(
                    "MavlinkFrames",
                    vec![repeated(field("frames", 1, Type::Message, Some(".hippo3d.MavlinkFrame")))],
                ),
                message(
                    "View",
                    vec![
                        field("template", 1, Type::Uint64, None),
                        field("score", 2, Type::Double, None),
                        field("new_template", 3, Type::Bool, None),
                        field("features", 4, Type::Uint32, None),
                        repeated(field("candidates", 5, Type::Message, Some(".hippo3d.Candidate"))),
                        field("heading_measured", 6, Type::Bool, None),
                        field("heading_change_deg", 7, Type::Double, None),
                        field("offset_measured", 8, Type::Bool, None),
                        field("offset_forward_m", 9, Type::Double, None),
                        field("offset_starboard_m", 10, Type::Double, None),
                    ],
                ),
                message(
                    "Candidate",
                    vec![
                        field("template", 1, Type::Uint64, None),
                        field("similarity", 2, Type::Float, None),
                        field("inliers", 3, Type::Uint32, None),
                    ],
                ),
                message(
                    "Status",
                    vec![
                        field("position_sigma_m", 1, Type::Double, None),
                        field("yaw_sigma_deg", 2, Type::Double, None),
                        field("experiences", 3, Type::Uint32, None),
                        field("links", 4, Type::Uint32, None),
                        field("loop_closures", 5, Type::Uint32, None),
                        field("templates", 6, Type::Uint32, None),
                        field("recognitions", 7, Type::Uint32, None),
                        field("dvl_ok", 8, Type::Bool, None),
                        field("odometry_age_s", 9, Type::Double, None),
                        field("dead_reckoning_difference_m", 10, Type::Double, None),
                        field("depth_m", 11, Type::Double, None),
                    ],
                ),
            ],
            ..Default::default()
        };
        FileDescriptorSet { file: vec![file] }.encode_to_vec()
    })
}

macro_rules! encode_as {
    ($ty:ty, $name:literal) => {
        impl Encode for $ty {
            type Error = prost::EncodeError;

            fn get_schema() -> Option<Schema> {
                Some(Schema::new($name, "protobuf", descriptor_set()))
            }

            fn get_message_encoding() -> String {
                "protobuf".to_string()
            }

            fn encode(&self, buf: &mut impl BufMut) -> Result<(), Self::Error> {
                Message::encode(self, buf)
            }

            fn encoded_len(&self) -> Option<usize> {
                Some(Message::encoded_len(self))
            }
        }
    };
}

encode_as!(MavlinkFrames, "hippo3d.MavlinkFrames");
encode_as!(View, "hippo3d.View");
encode_as!(Status, "hippo3d.Status");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_descriptor_names_every_field_with_its_tag() {
        let set = FileDescriptorSet::decode(descriptor_set()).unwrap();
        let file = &set.file[0];
        let status = file.message_type.iter().find(|m| m.name() == "Status").unwrap();
        assert_eq!(status.field.len(), 11);
        assert!(status.field.iter().enumerate().all(|(i, f)| f.number() == i as i32 + 1));
        assert_eq!(json_name("dead_reckoning_difference_m"), "deadReckoningDifferenceM");
        // An encoded status decodes to itself.
        let s = Status { position_sigma_m: 1.5, experiences: 7, dvl_ok: true, ..Default::default() };
        assert_eq!(Status::decode(s.encode_to_vec().as_slice()).unwrap(), s);
    }
}
