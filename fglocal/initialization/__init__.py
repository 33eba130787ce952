"""Starting values: the paper's SDP relaxation (6 DOF), the exact yaw search (4 DOF), the
multi-hypothesis starts and the robust consensus."""
