defaults:
  - serial_schema
  - _self_
# In-process, one job after another (the default).
