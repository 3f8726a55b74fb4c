"""rcrl_backend: trains reward-conditioned agents from a compiled rewardlang spec."""
