"""Many agents with ranges between any two of them: the link-table problem, recursive
initialization through the one pipeline, one joint graph, simulated networks."""
