"""UniIntervene on TorchRL."""
