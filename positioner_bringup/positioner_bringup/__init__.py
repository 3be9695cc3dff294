"""Cell runner, bag recorder, parameter files, launch file and the positioner command line."""
