"""skyrelay's mock autopilot, split by concern (entry point: sitl/mock_autopilot.py).

consts, cli, geo; link (socket, framing, faults); mission (shared mission protocol),
ardupilot and px4 (personalities); commands; flight (flight model); streams; vehicle (state,
main loop)."""
