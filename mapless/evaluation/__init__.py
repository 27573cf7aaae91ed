"""Evaluation: batched episodes on the plant (runner), metrics, reactive baselines (planners),
the map-aware optimum (mapless.plant.shortest_path) and the Markdown report (report)."""
