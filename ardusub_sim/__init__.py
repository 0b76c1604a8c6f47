"""A simulated ArduSub vehicle (an alternative plant): ArduSub's pilot-input pipeline written from
the firmware source (``firmware``), served on MAVLink (``vehicle``). Shares no code with
``bridge/``."""
