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
  least-squares fit of model 'power' to 10 rows of the simulated expert of positioner_lab (positioner calibrate, seed 0) (AT63SR5 Air Torque, F79E003M Keystone, 3271 Samson, 37-9 Masoneilan, R250 Polna, 271 Samson, R1-400 Polna, 38-13 Masoneilan, 37-13 Masoneilan, R1000 Polna) by positioner_autotune.rules.fit_rules.
  Limits: the controller ranges, the highest divided by 1.5 so that criterion (b) (+50 %) stays within them.
  Fit: R1 r2 0.553, R2 r2 0.563, R3 r2 0.263, R4 r2 0.225, R5 r2 0.434, R6 r2 0.425, R7 r2 0.990, R8 r2 0.908.
up:
  kp:
    a: 48.771947362915796
    b: 0.18548087583569486
  ti_s:
    a: 160.00304550705863
    b: 0.5046943423317007
  td_s:
    a: 0.004393224266904114
    b: -0.3012152306564505
  tr_s:
    a: 1.77499401769616
    b: 1.0429831109537286
down:
  kp:
    a: 41.3571333344269
    b: 0.18367604938219298
  ti_s:
    a: 106.16782586922726
    b: 0.4582807185960131
  td_s:
    a: 0.0057125953078390945
    b: -0.29268668293720906
  tr_s:
    a: 0.7372655849803839
    b: 0.9803954414994943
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
