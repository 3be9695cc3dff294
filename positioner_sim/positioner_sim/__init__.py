"""Physics of a single-action spring-diaphragm actuator with its I/P transducer, Table 1 presets,
and the actuator_sim node."""
