"""Optimization oracle (CasADi NLP + MILP relaxation); see the oracle issue."""
