# The ten actuators of Table 1 (Bartys, Energies 2020, 13, 4604), read by positioner_sim.presets.
#
# Where every number comes from, by section:
#   table1       the paper's Table 1 verbatim (reverse action where it marks *)); volume_dm3 is the
#                swept volume A x stroke, diameter_mm is informative only.
#   table2       the paper's Table 2 verbatim: the reference T_up / T_down of Algorithm 1.
#   assumption   engineering choices, each with its reason in the comment beside it.
#   calibration  written by `python tools/calibrate_presets.py --write`: the effective ISO 6358
#                conductances (dm3/(s bar), I/P booster with fittings and tubing) for which
#                Algorithm 1 on the noise-free simulator measures table2.
# Everything not listed is a size-scaled default of positioner_sim.model.params_from_geometry
# (dead volume, critical ratios b = 0.3, polytropic n = 1.3, I/P lag and dead band, moving mass,
# damping, stiction ratio, sensor span and noise), whose reasons are given there.
presets:
  - name: AT63SR5 Air Torque
    table1: {stroke_mm: 20.0, diameter_mm: 63, area_cm2: 31.2, volume_dm3: 0.063, supply_kpa: 600, action: normal}
    table2: {t_up_s: 0.11, t_down_s: 0.25}
    assumption:
      bench_kpa: [200, 400]       # spring set of a 6 bar supply; lower than F79E003M's, so T_down/T_up is higher
      hysteresis: 0.04            # rack-and-pinion: more friction than a diaphragm
      stop_discharged_mm: 0.6     # real travel limits of this assembly, inside the rated stroke
      stop_charged_mm: 19.4
    calibration:
      charge_conductance_dm3_s_bar: 0.3196
      discharge_conductance_dm3_s_bar: 0.2035
  - name: F79E003M Keystone
    table1: {stroke_mm: 20.0, diameter_mm: 63, area_cm2: 31.2, volume_dm3: 0.063, supply_kpa: 600, action: normal}
    table2: {t_up_s: 0.24, t_down_s: 0.28}
    assumption:
      bench_kpa: [300, 500]       # stiffer spring set: charging nears supply (slow), discharge starts high (fast)
      hysteresis: 0.04            # rack-and-pinion, as the AT63
      stop_discharged_mm: 0.8
      stop_charged_mm: 19.0
    calibration:
      charge_conductance_dm3_s_bar: 0.1701
      discharge_conductance_dm3_s_bar: 0.1655
  - name: 3271 Samson
    table1: {stroke_mm: 15.0, diameter_mm: 100, area_cm2: 80.0, volume_dm3: 0.120, supply_kpa: 600, action: normal}
    table2: {t_up_s: 0.14, t_down_s: 0.69}
    assumption:
      bench_kpa: [40, 120]        # a standard 0.4-1.2 bar spring range; low bench under 600 kPa: T_down/T_up large
      hysteresis: 0.02
      stop_discharged_mm: 0.3
      stop_charged_mm: 14.6
    calibration:
      charge_conductance_dm3_s_bar: 0.1792
      discharge_conductance_dm3_s_bar: 0.142
  - name: 37-9 Masoneilan
    table1: {stroke_mm: 12.7, diameter_mm: 192, area_cm2: 290, volume_dm3: 0.368, supply_kpa: 140, action: normal}
    table2: {t_up_s: 0.93, t_down_s: 2.07}
    assumption:
      bench_kpa: [20, 100]        # the 20-100 kPa range the paper uses with a 140 kPa supply (Fig. 19)
      hysteresis: 0.10            # Fig. 18: this assembly's initial hysteresis was 10 % wide
      stop_discharged_mm: 0.4
      stop_charged_mm: 12.2
    calibration:
      charge_conductance_dm3_s_bar: 0.2171
      discharge_conductance_dm3_s_bar: 0.1502
  - name: R250 Polna
    table1: {stroke_mm: 20.0, diameter_mm: 178, area_cm2: 250, volume_dm3: 0.500, supply_kpa: 240, action: reverse}
    table2: {t_up_s: 0.68, t_down_s: 2.40}
    assumption:
      bench_kpa: [40, 200]        # a 0.4-2.0 bar range fitting the 240 kPa supply
      hysteresis: 0.03
      stop_discharged_mm: 0.6
      stop_charged_mm: 19.2
    calibration:
      charge_conductance_dm3_s_bar: 0.3996
      discharge_conductance_dm3_s_bar: 0.1771
  - name: 271 Samson
    table1: {stroke_mm: 15.0, diameter_mm: 211, area_cm2: 350, volume_dm3: 0.525, supply_kpa: 140, action: normal}
    table2: {t_up_s: 0.93, t_down_s: 2.23}
    assumption:
      bench_kpa: [20, 100]        # 20-100 kPa with a 140 kPa supply, as Fig. 19
      hysteresis: 0.02
      stop_discharged_mm: 0.5
      stop_charged_mm: 14.4
    calibration:
      charge_conductance_dm3_s_bar: 0.2956
      discharge_conductance_dm3_s_bar: 0.1953
  - name: R1-400 Polna
    table1: {stroke_mm: 20.0, diameter_mm: 226, area_cm2: 400, volume_dm3: 0.800, supply_kpa: 400, action: reverse}
    table2: {t_up_s: 2.40, t_down_s: 5.13}
    assumption:
      bench_kpa: [80, 240]        # Fig. 20: nominal bench range 80-240 kPa at 400 kPa supply
      hysteresis: 0.03
      stop_discharged_mm: 0.6
      stop_charged_mm: 19.2
    calibration:
      charge_conductance_dm3_s_bar: 0.1274
      discharge_conductance_dm3_s_bar: 0.1242
  - name: 38-13 Masoneilan
    table1: {stroke_mm: 38.1, diameter_mm: 320, area_cm2: 677, volume_dm3: 2.581, supply_kpa: 140, action: reverse}
    table2: {t_up_s: 5.79, t_down_s: 9.95}
    assumption:
      bench_kpa: [20, 100]        # 20-100 kPa with a 140 kPa supply, as Fig. 19
      hysteresis: 0.02
      stop_discharged_mm: 1.1
      stop_charged_mm: 36.6
    calibration:
      charge_conductance_dm3_s_bar: 0.2273
      discharge_conductance_dm3_s_bar: 0.2147
  - name: 37-13 Masoneilan
    table1: {stroke_mm: 38.1, diameter_mm: 320, area_cm2: 677, volume_dm3: 2.581, supply_kpa: 200, action: normal}
    table2: {t_up_s: 5.70, t_down_s: 16.51}
    assumption:
      bench_kpa: [20, 100]        # Fig. 19 (whose caption says 140 kPa supply; Table 1's 200 kPa is kept)
      hysteresis: 0.01            # Fig. 19: an unloaded actuator
      stop_discharged_mm: 1.5
      stop_charged_mm: 36.9
    calibration:
      charge_conductance_dm3_s_bar: 0.1702
      discharge_conductance_dm3_s_bar: 0.1288
  - name: R1000 Polna
    table1: {stroke_mm: 50.0, diameter_mm: 357, area_cm2: 1000, volume_dm3: 5.000, supply_kpa: 400, action: reverse}
    table2: {t_up_s: 7.88, t_down_s: 23.98}
    assumption:
      bench_kpa: [80, 240]        # same family and supply as the R1-400 (Fig. 20)
      hysteresis: 0.03
      stop_discharged_mm: 1.5
      stop_charged_mm: 48.0
    calibration:
      charge_conductance_dm3_s_bar: 0.2392
      discharge_conductance_dm3_s_bar: 0.1651
