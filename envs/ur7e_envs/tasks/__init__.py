"""The five UR7e tasks (imported lazily by the Gymnasium registry)."""
