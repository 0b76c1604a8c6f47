"""The contract every dp-hil process shares: math helpers, vehicle description, messages.

This package imports nothing else of the project (floor 1 of the layering in the README).
"""
