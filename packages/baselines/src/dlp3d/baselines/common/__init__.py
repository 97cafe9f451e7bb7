"""Building blocks shared by the baselines: modality handling, conv stacks, slot attention, losses."""
