"""Building blocks that methods share: the method interface and its parameter declarations, policy
forms and search boxes, the exact cost/gradient oracle, the LMI toolkit and generalised plants,
rollouts, input perturbations and the model-free `Environment`.

Imports only `bench.kernel` (and, for type hints and data, ``problems``); see docs/architecture.md.
"""
