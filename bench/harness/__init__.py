"""The harness: suites, planning and running cells, executors, the results store, scoring and storing
controllers and policies made outside lqgbench (`submit`), provenance and progress. It imports
``problems`` and ``methods`` (which never import it); see docs/architecture.md.
"""
