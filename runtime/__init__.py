"""What every dp-hil process runs on: the Zenoh session and its security, command-line helpers,
clocks, throttling, latency histograms, real-time scheduling, sample sources and the compiled
codecs of the hot messages (``wirekernel``).

Imports only ``interfaces`` of the project (the layering of docs/design-notes.md, checked by
``make lint``).
"""
