tracker: {name: golden, driver: liberty, rate_hz: 240, units: cm, output: [2, 4, 8, 9, 1],
          stations: [1, 2, 3]}
skeleton: {2: 1, 3: 2}
fill: {mode: predict, max_gap_frames: 30, stale: true}
