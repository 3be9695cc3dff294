# positioner_autotune defaults.
/**:
  ros__parameters:
    controller_node: positioner_controller   # relative: the controller of this cell's namespace
    basis: both                               # up (T_up rules), down (T_down rules) or both
    rules_file: ''                            # '' = the rules shipped with positioner_autotune
    save_to: ''                               # a params YAML to write the autotuned settings to
    stale_input_s: 1.0
    service_timeout_s: 2.0
