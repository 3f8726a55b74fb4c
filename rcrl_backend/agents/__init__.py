"""Agents: SimbaV2 with reward conditioning (`simbav2`) and its configuration presets (`config`)."""
