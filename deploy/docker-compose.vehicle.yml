# The mission flown by a MAVLink vehicle, over docker-compose.yml: the
# stand-in autopilot (petrel-vehicle-sim, PX4's offboard behaviour) in its own
# container at the trial's start, the edge commanding it over MAVLink/UDP
# (udpin on 14540, where PX4 sends), the simulator playing the obstacles to
# the vehicle's measured position and judging it.
#   deploy/build-image.sh
#   cd deploy && SCENARIO=dynamic-1 docker-compose -f docker-compose.yml -f docker-compose.vehicle.yml \
#     up --abort-on-container-exit --exit-code-from sim
version: "2.4"

services:
  vehicle:
    image: petrel:latest
    init: true
    depends_on: [edge]
    command: ["petrel-vehicle-sim", "--connect", "edge:14540", "--scenario", "scenarios/${SCENARIO:-dynamic-1}.toml"]
  edge:
    command: ["petrel-edge", "--scenario", "scenarios/${SCENARIO:-dynamic-1}.toml", "--vehicle", "mavlink:udpin:0.0.0.0:14540", "--arm",
              "--cfg", "transport/auth/usrpwd/user:\"edge\"", "--cfg", "transport/auth/usrpwd/password:\"edge-secret\"",
              "-m", "client"]
  sim:
    depends_on: [router, relay, tracker, projector, sampler, edge, vehicle]
    command: ["petrel-sim", "--vehicle", "--scenario", "scenarios/${SCENARIO:-dynamic-1}.toml", "--planner", "${PLANNER:-dsafempc}",
              "--wait-for", "relay,tracker,projector,sampler,edge", "--report", "/out/${SCENARIO:-dynamic-1}",
              "--cfg", "transport/auth/usrpwd/user:\"sim\"", "--cfg", "transport/auth/usrpwd/password:\"sim-secret\"",
              "-m", "client"]
