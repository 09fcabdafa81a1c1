# ROS 2 bag in MCAP (rosbag2 storage plugin mcap; cdr messages decoded from the message
# definitions in the file). Each rig field is a topic and a field path; topics are joined on
# log time within join.tolerance_ms (the valve holds its last command). These topics are
# the defaults; name yours under columns (add p_r_pa for a reservoir sensor).
dialect: ros2
description: ROS 2 bag (MCAP, cdr) with JointState, FluidPressure and Bool topics
columns:
  x_m:    {topic: /joint_states, field: "position[0]", unit: m}
  p_a_pa: {topic: /cylinder/pressure_a, field: fluid_pressure, unit: Pa, reference: absolute}
  p_b_pa: {topic: /cylinder/pressure_b, field: fluid_pressure, unit: Pa, reference: absolute}
  p_s_pa: {topic: /cylinder/pressure_supply, field: fluid_pressure, unit: Pa, reference: absolute}
  valve:  {topic: /cylinder/valve_cmd, field: data}
join: {tolerance_ms: 1.0}
