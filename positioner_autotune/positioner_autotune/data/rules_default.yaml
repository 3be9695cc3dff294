# positioner_autotune rules R1-R8, T in s.
# Laws: proportional y = a*T, power y = a*T^b, exponential y = a*exp(b*T), saturating y = a*T/(T+b).
# Model 'saturating':
#   R1 up.kp: saturating
#   R2 down.kp: saturating
#   R3 up.ti_s: power
#   R4 down.ti_s: power
#   R5 up.td_s: power
#   R6 down.td_s: power
#   R7 up.tr_s: power
#   R8 down.tr_s: power
model: saturating
provenance: |-
  least-squares fit of model 'saturating' to 10 rows of the simulated expert of positioner_lab (positioner calibrate, seed 0) (AT63SR5 Air Torque, F79E003M Keystone, 3271 Samson, 37-9 Masoneilan, R250 Polna, 271 Samson, R1-400 Polna, 38-13 Masoneilan, 37-13 Masoneilan, R1000 Polna) by positioner_autotune.rules.fit_rules.
  Limits: the controller ranges, the highest divided by 1.5 so that criterion (b) (+50 %) stays within them.
  Fit: R1 r2 0.784, R2 r2 0.937, R3 r2 0.522, R4 r2 0.422, R5 r2 0.479, R6 r2 0.471, R7 r2 0.991, R8 r2 0.903.
up:
  kp:
    a: 66.09804096156172
    b: 0.20208265572348758
  ti_s:
    a: 362.24528197806603
    b: 0.9814315393434486
  td_s:
    a: 0.004709011939736084
    b: -0.30446902961833644
  tr_s:
    a: 1.8140737064435686
    b: 1.0604418272508218
down:
  kp:
    a: 66.84300231612839
    b: 0.5038809683671608
  ti_s:
    a: 167.0810069357985
    b: 0.8655745404156534
  td_s:
    a: 0.0061445531276182646
    b: -0.29653856664439704
  tr_s:
    a: 0.744619489123131
    b: 0.9937335186849731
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
