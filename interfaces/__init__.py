"""The wire contract every dp-hil process shares: message definitions and codecs, CDR, the
flat layouts of the hot messages, key expressions, field validation and the error vocabulary.

This package imports nothing else of the project (the layering of docs/design-notes.md, checked
by ``make lint``).
"""
