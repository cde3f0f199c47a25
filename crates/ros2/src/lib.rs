//! contactd on ROS 2 without a ROS install: the pure parts of looking like a ROS 2 (Jazzy,
//! `rmw_zenoh_cpp`) publisher. No I/O, no Zenoh, no async: the daemon's Zenoh publisher calls
//! these functions and owns the session.
//!
//! - [`cdr`]: XCDR1 little-endian writer and reader (also used by `contactd-recording` for MCAP);
//! - [`msgs`]: `geometry_msgs/msg/WrenchStamped` and `contactd_msgs/msg/ContactState` encoders
//!   into a reusable buffer, and decoders;
//! - [`type_hash`]: RIHS01 type hashes computed as `rosidl_generator_type_description` does,
//!   checked against hashes ROS 2 published;
//! - [`rmw`]: rmw_zenoh's data key expressions, liveliness tokens, QoS strings and attachments.
//!
//! `docs/ros2.md` is the specification: messages, byte layouts, key expressions, tokens,
//! attachment bytes, and what was and was not verified.

pub mod cdr;
pub mod msgs;
pub mod rmw;
pub mod type_hash;

pub use cdr::{CdrError, CdrReader, CdrWriter, Header, Time};
pub use msgs::{
    ContactState, ContactStateOwned, decode_contact_state, decode_wrench_stamped,
    encode_contact_state, encode_wrench_stamped,
};
pub use rmw::{
    ATTACHMENT_LEN, Attachment, CLASSIFIER_OUTPUT, CONTACT_STATE, NodeIdentity, Qos, RosType,
    WRENCH_STAMPED, attachment, attachment_keyed, node_liveliness_token,
    publisher_liveliness_token, topic_key_expr,
};
