# ArduCopter-style battery failsafe and a GPS outage.
# Run with: sitl-mock --count 4 --personality arducopter --origin 47.397742,8.545594,488 \
#           --scenario configs/scenarios/battery_and_gps.yaml
name: battery failsafe and GPS loss
events:
  - at: 0
    fault: set_param        # RTL when the battery turns critical (ArduPilot BATT_FS_CRT_ACT)
    vehicles: all
    name: BATT_FS_CRT_ACT
    value: 2
  - at: 60
    fault: battery_failure  # the pack drops to 4 %: critical -> RTL
    vehicles: [0]
    remaining_percent: 4
  - at: 90
    fault: gps_loss         # no fix: a vehicle in a position mode lands
    vehicles: [3]
  - at: 120
    fault: gps_restore
    vehicles: [3]
