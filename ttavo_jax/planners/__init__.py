"""Planners: the interface every planner implements, and the ones that ship.

Entry points: ``api.Planner`` (the interface), ``registry.load`` / ``for_config`` (a
reference → a planner), ``host.host_planner`` (NumPy planners); docs/planners.md.
"""
