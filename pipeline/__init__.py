"""pipeline: the GAT-Grasp runtime (pointing → retrieval → transfer → rotation mapping → grasp → robot)."""
