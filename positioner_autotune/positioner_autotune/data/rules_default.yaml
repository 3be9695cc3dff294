# positioner_autotune rules R1-R8, T in s.
# Laws: proportional y = a*T, power y = a*T^b, exponential y = a*exp(b*T).
# Model 'power':
#   R1 up.kp: power
#   R2 down.kp: power
#   R3 up.ti_s: power
#   R4 down.ti_s: power
#   R5 up.td_s: power
#   R6 down.td_s: power
#   R7 up.tr_s: power
#   R8 down.tr_s: power
model: power
provenance: |-
  least-squares fit of model 'power' to 9 rows of the simulated expert of positioner_lab (positioner calibrate, seed 0; left out, no setting of the grid meeting (a)-(e): 37-9 Masoneilan) (AT63SR5 Air Torque, F79E003M Keystone, 3271 Samson, R250 Polna, 271 Samson, R1-400 Polna, 38-13 Masoneilan, 37-13 Masoneilan, R1000 Polna) by positioner_autotune.rules.fit_rules.
  Limits: the controller ranges, the highest divided by 1.5 so that criterion (b) (+50 %) stays within them.
  Fit: R1 r2 0.621, R2 r2 0.715, R3 r2 0.194, R4 r2 0.094, R5 r2 0.188, R6 r2 0.099, R7 r2 0.977, R8 r2 0.882.
up:
  kp:
    a: 45.46981253925163
    b: 0.2131697217040451
  ti_s:
    a: 104.5758305215856
    b: 0.3672264147634372
  td_s:
    a: 0.005036071866098392
    b: -0.15722361409218358
  tr_s:
    a: 1.59506121238168
    b: 1.0659374723863975
down:
  kp:
    a: 37.09102404698071
    b: 0.22428148248033308
  ti_s:
    a: 83.78687048136881
    b: 0.250560278626331
  td_s:
    a: 0.005561346646506671
    b: -0.11181742843908929
  tr_s:
    a: 0.6513444860979973
    b: 0.9924256936379
limits:
  kp:
  - 0.01
  - 66.66666666666667
  ti_s:
  - 0.01
  - 6666.666666666667
  td_s:
  - 0.0
  - 6.666666666666667
  tr_s:
  - 0.0
  - 400.0
