"""Rotation-free triangle shell (basic shell triangle) with the membrane law of shell_iga."""
