tracker: {driver: fastrak, rate_hz: 120, units: mm, output: [2, 4, 1], stations: [1, 2]}
skeleton: {2: 1}
fill: {max_gap_frames: 20, stale: true}
