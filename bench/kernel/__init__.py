"""The numerical kernel: what problems and methods may import.

LTI helpers, margins, the controller and its closed loop with a plant, the LQG solution, the one
scorer and its Monte Carlo check, plus the project's exceptions, data validation and the plugin
registry. Nothing here imports ``problems``, ``methods``, `bench.toolkit`, `bench.harness` or
`bench.report` (see docs/architecture.md).
"""
