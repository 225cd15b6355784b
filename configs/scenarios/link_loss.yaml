# Vehicle 1 goes silent for 20 s (radio/companion link dead; it keeps flying on its own
# failsafes), then comes back. Vehicle 2 gets a lossy, slow link for the whole run.
name: link loss and a degraded link
events:
  - at: 0
    fault: packet_loss
    vehicles: [2]
    percent: 20
  - at: 0
    fault: latency
    vehicles: [2]
    seconds: 0.15
  - at: 30
    fault: kill
    vehicles: [1]
  - at: 50
    fault: revive
    vehicles: [1]
