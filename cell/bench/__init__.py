"""The benchmarks (`cell bench NAME`): each measures one target and returns its figures."""
