"""Contraction tracker: inverse feedforward plus state feedback pressure setpoints."""
