"""The harness: suites, planning and running cells, executors, the results store, provenance and
progress. It imports ``problems`` and ``methods`` (which never import it); see docs/architecture.md.
"""
