"""Forklift control priors: base control (eqs. 8-10), forks (eq. 11), classical controller."""
