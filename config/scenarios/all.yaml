# The whole library (issue 11's sets): avc sweep config/scenarios/all.yaml [--set ...] [--workers N]
include:
  - nominal.yaml
  - model_error.yaml
  - disturbance_changes.yaml
  - ecp_encoders.yaml
  - two_harmonics.yaml
  - zero_disturbance.yaml
