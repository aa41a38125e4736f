"""The property-estimation benchmark: built in the benchmark issue."""
