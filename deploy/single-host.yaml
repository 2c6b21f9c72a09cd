# Everything on one machine: one router, all services, the FMU plant. The embedded default.
robot: robots/fum_scara.yaml
gains: gains.yaml
plant: fmu                 # fmu | board
mode: lockstep             # lockstep (deterministic, as fast as it goes) | realtime (1 kHz wall clock)
servo: in_plant            # in_plant: the position controller runs in the plant's process (no servo
                           # round trip on the bus) | process: its own service, a Zenoh round trip per cycle
rates: {plant: 1000, chain: 100}  # Hz: servo loop (plant, position); hand chain (sensor, supervisor, impedance, operator)
latency:                   # declared one-way link latencies [s], used by check-stability
  plant_position: 0.0003
  position_plant: 0.0003
  plant_sensor: 0.0003
  sensor_impedance: 0.0003
  supervisor_impedance: 0.0003
  impedance_position: 0.0003
timeouts: {command_stale: 0.010, lockstep_wait: 4.0}
restart: {max_restarts: 5, backoff_s: 0.2, backoff_max_s: 5.0}
scouting_multicast: false
priority: {plant: 60, position: 60, operator: 60, sensor: 55, supervisor: 55, impedance: 55}
  # realtime mode: SCHED_FIFO for the servo path (and the simulated hand the FMU plant waits
  # for) and, below it, the hand chain, whose setpoints are the servo side's heartbeat (a chain
  # starved by other programs would brake the arm); needs root or CAP_SYS_NICE, else normal priority
hosts:
  local:
    router: {listen: ["tls/127.0.0.1:7447"]}
    services: [plant, sensor, supervisor, impedance, position, operator, recorder]
security:                  # mTLS on every Zenoh link, default-deny ACL from the message graph
  certs: certs             # one folder per host: its router's and services' certificates + ca.pem
  create: true             # development: the CA (certs-ca/) and certificates made here on first use;
                           # the router warns that the CA key is on this machine
