# Nobody touches the handle: for runs where a trajectory drives the position controller
# (position tracking, replay). The FMU plant still wants a hand command each cycle.
name: hands_off
description: the operator keeps their hands off the robot
engage: false
