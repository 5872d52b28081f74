"""The report: terminal and markdown tables, the seed's perturbation figures, the cost-margin
trade-off (figure and matched-margin table) and row export. It reads stored rows and nothing else:
every number it prints comes from a row (see docs/architecture.md).
"""
