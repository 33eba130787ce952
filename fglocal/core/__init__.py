"""Core data and tools shared by every stage: the validated problem, normalisation, rotations,
findings (code + message), gtsam keys, and the one way to map work over processes."""
