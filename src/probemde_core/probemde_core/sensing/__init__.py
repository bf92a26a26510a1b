"""Touch sensors a probing loop touches through: ground-truth depth and the simulated arms."""
