"""Reading, validating and writing throwcli's files. Computation lives elsewhere."""
