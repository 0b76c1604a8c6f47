"""Every run as an MCAP file, and what is done with it.

- :mod:`recordings.recorder`: the recorder process (``hil record``; ``hil run`` starts one);
  its command line is :mod:`recordings.recorder_cli`, thread priorities :mod:`recordings.priority`.
- :mod:`recordings.replay`: re-run the controller over a recording, compare the wrenches.
- :mod:`recordings.play`: republish a recording onto Zenoh.
- :mod:`recordings.report`: metrics and a figure of a recording.
- :mod:`recordings.channels`, :mod:`recordings.tf`, :mod:`recordings.metadata`: what a
  recording holds; :mod:`recordings.mcap_scan`, :mod:`recordings.batch`,
  :mod:`recordings.recording`: reading it back fast.
- ``reference/``: the committed reference recordings (``python -m hil.make_reference``);
  ``foxglove/``: the Foxglove layout.
"""
