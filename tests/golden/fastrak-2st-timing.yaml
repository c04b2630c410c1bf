tracker: {driver: fastrak, rate_hz: 120, units: cm, output: [2, 4, 1], stations: [1, 2],
          jitter_s: 0.004}
skeleton: {2: 1}
fill: {mode: hold, max_gap_frames: 20, stale: false}
