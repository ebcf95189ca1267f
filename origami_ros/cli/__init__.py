"""Console scripts (origami-train, -eval, -paper, -bringup, -topic-echo, -bag-info)."""
