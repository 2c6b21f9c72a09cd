# Two hosts: `rt` runs the servo loop next to the robot, `supervisory` the hand-guiding layer.
# Both can run on one machine (different ports), which is how the tests run it.
robot: robots/fum_scara.yaml
gains: gains.yaml
plant: fmu
mode: lockstep
servo: in_plant            # in_plant: the position controller runs in the plant's process (no servo
                           # round trip on the bus) | process: its own service, a Zenoh round trip per cycle
rates: {plant: 1000, chain: 100}  # Hz: servo loop (plant, position); hand chain (sensor, supervisor, impedance, operator)
latency:                   # [s]; links that cross hosts carry a LAN hop (~1 ms budget)
  plant_position: 0.0003
  position_plant: 0.0003
  plant_sensor: 0.0003
  sensor_impedance: 0.0010
  supervisor_impedance: 0.0003
  impedance_position: 0.0010
timeouts: {command_stale: 0.010, lockstep_wait: 4.0}
restart: {max_restarts: 5, backoff_s: 0.2, backoff_max_s: 5.0}
scouting_multicast: false
priority: {plant: 60, position: 60, operator: 60, sensor: 55, supervisor: 55, impedance: 55, router: 65}
  # realtime mode: SCHED_FIFO for the servo path (and the simulated hand the FMU plant waits
  # for) and, below it, the hand chain, whose setpoints are the servo side's heartbeat (a chain
  # starved by other programs would brake the arm); needs root or CAP_SYS_NICE, else normal
  # priority. The routers carry every message between the hosts, so every service waits on
  # them: they run above all of them. (At 55, below the plant and the operator, the grip
  # stalled the routers' deliveries by 14-39 ms and tripped the 16 ms heartbeat in every
  # two-host run: a priority inversion. At 65: no trip in 6 of 6 runs.)
hosts:
  rt:
    router: {listen: ["tls/127.0.0.1:7447"]}
    services: [plant, position, sensor]
  supervisory:
    router: {listen: ["tls/127.0.0.1:7448"], connect: ["tls/127.0.0.1:7447"]}
    services: [supervisor, impedance, operator, recorder]
security:                  # mTLS on every Zenoh link, default-deny ACL from the message graph
  certs: certs-two-host    # one folder per host (rt/, supervisory/): its certificates + ca.pem;
                           # the CA by default in certs-two-host-ca/ beside it (not in certs/,
                           # the single-host folder)
  create: true             # both hosts on one machine (the tests). On two machines: run
                           # `leadthrough certs deploy/two-host.yaml --ca /media/offline/ca` once,
                           # copy certs-two-host/rt/ to rt and certs-two-host/supervisory/ to
                           # supervisory, keep the CA folder offline, and set create: false
                           # (`up` and the routers refuse a readable certs-two-host-ca/ca.key)
