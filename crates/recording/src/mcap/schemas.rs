//! Schema texts embedded in every file (ros2msg for CDR channels, JSON Schema for JSON ones).

/// `ros2msg` text of `geometry_msgs/msg/WrenchStamped`, byte for byte as `mcap_ros2` expects.
pub const WRENCH_STAMPED: &str = "std_msgs/Header header
geometry_msgs/Wrench wrench
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Wrench
Vector3 force
Vector3 torque
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z";

/// `ros2msg` text of `geometry_msgs/msg/PoseStamped`.
pub const POSE_STAMPED: &str = "std_msgs/Header header
geometry_msgs/Pose pose
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Pose
Point position
Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w";

/// `ros2msg` text of `sensor_msgs/msg/JointState`.
pub const JOINT_STATE: &str = "std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec";

/// `ros2msg` text of `contactd_msgs/msg/ClassifierOutput`, our own type: the classifier's output
/// for one sample in one message (`docs/recording-format.md` has the field meanings). The phase
/// names are not repeated per message: they are the channel's `phase_names` metadata (a JSON
/// array) and the session's.
pub const CLASSIFIER_OUTPUT: &str = "builtin_interfaces/Time stamp
uint8 phase_index
uint8 phase_filtered_index
float32 confidence
uint32 flags
float32[] log_likelihood
float32[] posterior
float32[] posterior_filtered
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec";

/// JSON Schema of `lwr.PhaseLabel`.
pub const PHASE_LABEL: &str = r##"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"lwr.PhaseLabel","type":"object","properties":{"timestamp":{"$ref":"#/$defs/time"},"phase":{"type":"integer","minimum":0,"maximum":255,"description":"ground-truth label, 1..=N (0 = none)"},"name":{"type":"string"}},"required":["timestamp","phase","name"],"additionalProperties":false,"$defs":{"time":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"],"additionalProperties":false}}}"##;

/// JSON Schema of `lwr.PhaseLikelihoods`; non-finite numbers are written as `null`.
pub const PHASE_LIKELIHOODS: &str = r##"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"lwr.PhaseLikelihoods","type":"object","properties":{"timestamp":{"$ref":"#/$defs/time"},"phases":{"type":"array","items":{"type":"string"}},"log_likelihood":{"$ref":"#/$defs/numbers"},"posterior":{"$ref":"#/$defs/numbers"},"posterior_filtered":{"$ref":"#/$defs/numbers"}},"required":["timestamp","phases","log_likelihood","posterior","posterior_filtered"],"additionalProperties":false,"$defs":{"numbers":{"type":"array","items":{"type":["number","null"]}},"time":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"],"additionalProperties":false}}}"##;

/// JSON Schema of `lwr.PhaseDecision`. `unknown` and `novelty` are optional (absent in files
/// written before them, and from writers without a model's novelty).
pub const PHASE_DECISION: &str = r##"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"lwr.PhaseDecision","type":"object","properties":{"timestamp":{"$ref":"#/$defs/time"},"phase":{"type":"string"},"phase_index":{"type":"integer","minimum":0},"phase_filtered":{"type":"string"},"phase_filtered_index":{"type":"integer","minimum":0},"confidence":{"type":["number","null"]},"flags":{"type":"integer","minimum":0},"unknown":{"type":"boolean","description":"unlike every trained phase (novelty below the model's threshold); the phase is the nearest one. Absent in files that predate it"},"novelty":{"type":["number","null"],"description":"the best phase's log-likelihood, nats; null when not finite"}},"required":["timestamp","phase","phase_index","phase_filtered","phase_filtered_index","confidence","flags"],"additionalProperties":false,"$defs":{"time":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"],"additionalProperties":false}}}"##;

/// JSON Schema of `contactd.PriorExpected` (the behaviour prior's output per sample in contact):
/// expected wrench (GMR mean) and its standard deviation, the EMA-filtered measured wrench the
/// deviation was computed from, and the Mahalanobis deviation. Non-finite numbers are `null`.
pub const PRIOR_EXPECTED: &str = r##"{"$schema":"https://json-schema.org/draft/2020-12/schema","title":"contactd.PriorExpected","type":"object","properties":{"timestamp":{"$ref":"#/$defs/time"},"material":{"type":"string"},"time_since_contact_s":{"type":["number","null"],"minimum":0},"onset":{"type":"boolean"},"beyond_horizon":{"type":"boolean"},"expected_wrench":{"$ref":"#/$defs/wrench"},"expected_std":{"$ref":"#/$defs/wrench"},"filtered_wrench":{"$ref":"#/$defs/wrench"},"deviation":{"type":["number","null"],"minimum":0}},"required":["timestamp","material","time_since_contact_s","onset","beyond_horizon","expected_wrench","expected_std","filtered_wrench","deviation"],"additionalProperties":false,"$defs":{"time":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"],"additionalProperties":false},"wrench":{"type":"array","items":{"type":["number","null"]},"minItems":6,"maxItems":6,"description":"Fx Fy Fz (N) Tx Ty Tz (N m)"}}}"##;

#[cfg(test)]
mod tests {
    use super::*;

    const SEP: &str =
        "================================================================================";

    #[test]
    fn ros2msg_texts_use_80_char_separators_and_json_schemas_parse() {
        for text in [WRENCH_STAMPED, POSE_STAMPED, JOINT_STATE, CLASSIFIER_OUTPUT] {
            for line in text.lines().filter(|l| l.starts_with('=')) {
                assert_eq!(line, SEP);
            }
        }
        for s in [
            PHASE_LABEL,
            PHASE_LIKELIHOODS,
            PHASE_DECISION,
            PRIOR_EXPECTED,
        ] {
            let v: serde_json::Value = serde_json::from_str(s).unwrap();
            assert_eq!(v["type"], "object");
        }
    }
}
