# A short plan for the driver_sim node tests (metres): one release of each joint, the locked
# readings unequal, all inside the simulated robot's feasible band.
releases:
  - {released: 0, locked: [0.25, 0.27]}
  - {released: 1, locked: [0.23, 0.28]}
  - {released: 2, locked: [0.27, 0.24]}
