# The contact-phase classifier's output for one FRI measurement, published by contactd at the
# controller's rate (up to 1 kHz). Produced without ROS (crates/ros2); see docs/ros2.md.

# fri_state: the FRI state of the measurement (the KRC's FRI_STATE).
uint8 FRI_STATE_OFF=0
uint8 FRI_STATE_MON=1
uint8 FRI_STATE_CMD=2
# fri_quality: the link quality the KRC reported (FRI_QUALITY).
uint8 FRI_QUALITY_UNACCEPTABLE=0
uint8 FRI_QUALITY_BAD=1
uint8 FRI_QUALITY_OK=2
uint8 FRI_QUALITY_PERFECT=3
# decision / decision_filtered when there is none (no model, invalid sample).
uint8 NO_DECISION=255
# flags bits (the same bits as the contactd subscriber protocol's SAMPLE flags).
# Synthesised for a measurement the controller's counter says was lost.
uint32 FLAG_GAP_FILLED=1
# No measurement for the watchdog's cycles: the controller is considered lost.
uint32 FLAG_CONTROLLER_LOST=2
# The daemon runs without a model: no contact state.
uint32 FLAG_NO_MODEL=4
# The wrench was not finite; the classifier skipped it.
uint32 FLAG_INVALID_WRENCH=8
# A new controller session (counters restarted) was taken up.
uint32 FLAG_CONTROLLER_RESTARTED=16
# The controller fell back from command to monitor mode.
uint32 FLAG_FALLBACK_TO_MON=32
# A ring between daemon threads overflowed before this sample; samples were dropped.
uint32 FLAG_RING_OVERFLOW=64
# Unlike every trained phase (novelty below the model's threshold); the decisions still name
# the nearest phase.
uint32 FLAG_UNKNOWN_CONTACT=128

# stamp: CLOCK_REALTIME when the daemon received the measurement; frame_id: the robot's name.
std_msgs/Header header
# The daemon's sequence number: +1 per sample, gap fills and lost markers included.
uint64 seq
# The controller's send sequence counter (wraps at 65536).
uint16 fri_seq
# FRI_STATE_* of the measurement.
uint8 fri_state
# FRI_QUALITY_* of the measurement.
uint8 fri_quality
# The controller's own timestamp, s.
float32 fri_timestamp
# FLAG_* bits.
uint32 flags
# Whether the classifier produced an output for this sample; when false the decisions are
# NO_DECISION, the arrays may be empty and the numbers NaN.
bool valid
# FLAG_UNKNOWN_CONTACT as a bool.
bool unknown
# Raw decision: 0-based index into phases, or NO_DECISION.
uint8 decision
# Decision of the causal (temporally filtered) posterior: index into phases, or NO_DECISION.
uint8 decision_filtered
# Log-likelihood of the best phase minus the second best (raw), nats.
float64 margin
# The same for the filtered posterior (log scale).
float64 margin_filtered
# The model's novelty score: the best phase's log-likelihood, nats; below the model's threshold
# the sample is unknown contact. NaN when not valid.
float64 novelty
# phases[decision], or "" for NO_DECISION.
string phase
# phases[decision_filtered], or "" for NO_DECISION.
string phase_filtered
# The model's phase names, in model order (the same in every message of a session).
string[] phases
# Per-phase log-likelihood of this sample, nats (-inf allowed), in phases order.
float64[] log_likelihood
# Per-phase posterior of this sample alone, in phases order (sums to 1 when valid).
float64[] posterior
# Per-phase posterior of the causal filter, in phases order.
float64[] posterior_filtered
# The measured wrench (force N, torque N m) in the robot's tool frame as FRI reports it.
geometry_msgs/Wrench wrench
