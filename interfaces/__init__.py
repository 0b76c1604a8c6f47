"""The contract every dp-hil process shares: math helpers, vehicle description, messages.

This package imports nothing else of the project (the layering of docs/design-notes.md, checked
by ``make lint``).
"""
