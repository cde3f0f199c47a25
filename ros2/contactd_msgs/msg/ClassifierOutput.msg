# The classifier's output for one sample as contactd records it in MCAP files (channel
# /classifier/output; docs/recording-format.md). Values are narrowed to float32. The phase names
# are not repeated per message: they are the channel's phase_names metadata.

# Receive time of the measurement (CLOCK_REALTIME).
builtin_interfaces/Time stamp
# Raw decision, 0-based index into the phase names.
uint8 phase_index
# Decision of the causal filter, 0-based.
uint8 phase_filtered_index
# Raw posterior of phase_index.
float32 confidence
# Subscriber-protocol flag bits of the sample (as ContactState's FLAG_*).
uint32 flags
# Per-phase log-likelihoods (-inf stays -inf).
float32[] log_likelihood
# Per-phase posteriors of the sample alone.
float32[] posterior
# Per-phase posteriors of the causal filter.
float32[] posterior_filtered
