"""gtsam factors a user adds to their own graph (range to a known point, between agents, with
point variables, for any pose model with a bias) and the drop-in helpers that append them."""
