# positioner_autotune default rules R1-R8 (paper, section 5.2).
#
# PROVISIONAL: a later issue replaces these numbers with rules fitted (`positioner fit-rules`) to a
# simulated expert's tuning of the Table 1 actuators. Until then they are anchored on the only
# setting the paper publishes, and only there are they more than plausible.
#
# Laws: proportional y = a*T; power y = a*T^b; exponential y = a*exp(b*T); T in s.
# Model 'paper': R1 up.kp power (log kp linear in log T_up), R3/R5 up.ti_s/up.td_s proportional,
# R7 up.tr_s exponential; R2/R4/R6/R8 down.* proportional.
model: paper
provenance: |
  PROVISIONAL default rules, not fitted to any expert table.
  Anchor: the R1-400 Polna setting of the paper's Fig. 20 (kp 9.6, Ti 61 s, Td 0.07 s, Tr 15.2 s)
  at its Table 2 time constants (T_up 2.40 s, T_down 5.13 s); every rule passes through it.
  Proportional rules: a = setting / T at the anchor.
  R1 slope b = 0.95 and R7 rate b = 0.48 1/s: least squares, through the anchor, of R2 and R8 as
  evaluated at the ten Table 2 actuators against their T_up, so that the 'up' and 'down' rules
  agree across Table 2 as well as two straight lines can.
up:
  kp: {a: 4.178982508923236, b: 0.95}      # R1: 9.6 / 2.40^0.95
  ti_s: {a: 25.416666666666668}           # R3: 61 / 2.40
  td_s: {a: 0.029166666666666667}         # R5: 0.07 / 2.40
  tr_s: {a: 4.803262756116311, b: 0.48}    # R7: 15.2 * exp(-0.48 * 2.40)
down:
  kp: {a: 1.871345029239766}              # R2: 9.6 / 5.13
  ti_s: {a: 11.890838206627679}           # R4: 61 / 5.13
  td_s: {a: 0.013645224171539962}         # R6: 0.07 / 5.13
  tr_s: {a: 2.962962962962963}            # R8: 15.2 / 5.13
# The controller's parameter ranges: every setting is clamped into them.
limits:
  kp: [0.01, 100.0]
  ti_s: [0.01, 10000.0]
  td_s: [0.0, 10.0]
  tr_s: [0.0, 600.0]
