<?xml version="1.0" encoding="UTF-8"?>
<!-- Value references and start values must match sources/config.h and sources/model.c (checked by the tests). -->
<fmiModelDescription fmiVersion="3.0" modelName="ScaraPlant"
  description="FUM SCARA (horizontal 2-link arm, motors, friction, end stops, brake) with the operator's hand, encoders and a force sensor"
  instantiationToken="{5c1f3a52-8e0b-4f7c-9d2a-6b3e41a0c7d5}" generationTool="leadthrough plant_fmu" version="0.1.0"
  variableNamingConvention="flat" license="BSD-3-Clause">
  <CoSimulation modelIdentifier="ScaraPlant" canHandleVariableCommunicationStepSize="true" canGetAndSetFMUState="true"
    canSerializeFMUState="true" canReturnEarlyAfterIntermediateUpdate="false" hasEventMode="false" providesIntermediateUpdate="false"/>
  <UnitDefinitions>
    <Unit name="m"><BaseUnit m="1"/></Unit>
    <Unit name="kg"><BaseUnit kg="1"/></Unit>
    <Unit name="kg.m2"><BaseUnit kg="1" m="2"/></Unit>
    <Unit name="rad"><BaseUnit rad="1"/><DisplayUnit name="deg" factor="57.29577951308232"/></Unit>
    <Unit name="rad/s"><BaseUnit rad="1" s="-1"/></Unit>
    <Unit name="N"><BaseUnit kg="1" m="1" s="-2"/></Unit>
    <Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="N.m.s/rad"><BaseUnit kg="1" m="2" s="-1" rad="-1"/></Unit>
    <Unit name="N.m/rad"><BaseUnit kg="1" m="2" s="-2" rad="-1"/></Unit>
    <Unit name="N/m"><BaseUnit kg="1" s="-2"/></Unit>
    <Unit name="N.s/m"><BaseUnit kg="1" s="-1"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
    <Unit name="m/s"><BaseUnit m="1" s="-1"/></Unit>
    <Unit name="1"><BaseUnit/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="errors, e.g. refused parameter values"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.001"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" unit="s" description="simulation time"/>
    <Float64 name="link1_length" valueReference="1" causality="parameter" variability="fixed" unit="m" min="0" start="0.325" description="link 1 length (joint 1 to joint 2)"/>
    <Float64 name="link1_mass" valueReference="2" causality="parameter" variability="fixed" unit="kg" min="0" start="6.0" description="link 1 mass"/>
    <Float64 name="link1_com" valueReference="3" causality="parameter" variability="fixed" unit="m" min="0" start="0.16" description="link 1 centre of mass distance from joint 1"/>
    <Float64 name="link1_inertia" valueReference="4" causality="parameter" variability="fixed" unit="kg.m2" min="0" start="0.06" description="link 1 inertia about its centre of mass (z axis)"/>
    <Float64 name="link2_length" valueReference="5" causality="parameter" variability="fixed" unit="m" min="0" start="0.275" description="link 2 length (joint 2 to tool point)"/>
    <Float64 name="link2_mass" valueReference="6" causality="parameter" variability="fixed" unit="kg" min="0" start="3.5" description="link 2 mass"/>
    <Float64 name="link2_com" valueReference="7" causality="parameter" variability="fixed" unit="m" min="0" start="0.14" description="link 2 centre of mass distance from joint 2"/>
    <Float64 name="link2_inertia" valueReference="8" causality="parameter" variability="fixed" unit="kg.m2" min="0" start="0.025" description="link 2 inertia about its centre of mass (z axis)"/>
    <Float64 name="joint1_q_min" valueReference="9" causality="parameter" variability="fixed" unit="rad" displayUnit="deg" start="-1.9198621771937625" description="joint 1 range, lower end"/>
    <Float64 name="joint1_q_max" valueReference="10" causality="parameter" variability="fixed" unit="rad" displayUnit="deg" start="1.9198621771937625" description="joint 1 range, upper end"/>
    <Float64 name="joint1_end_stop_offset" valueReference="11" causality="parameter" variability="fixed" unit="rad" displayUnit="deg" min="0" start="0.008726646259971648" description="joint 1 hard stop this far past the range"/>
    <Float64 name="joint1_rotor_inertia" valueReference="12" causality="parameter" variability="fixed" unit="kg.m2" min="0" start="3.3e-05" description="joint 1 motor rotor inertia, motor side"/>
    <Float64 name="joint1_gear_ratio" valueReference="13" causality="parameter" variability="fixed" unit="1" min="0" start="100.0" description="joint 1 gear ratio (motor turns per joint turn)"/>
    <Float64 name="joint1_torque_max" valueReference="14" causality="parameter" variability="fixed" unit="N.m" min="0" start="60.0" description="joint 1 motor torque limit, joint side"/>
    <Float64 name="joint1_viscous" valueReference="15" causality="parameter" variability="fixed" unit="N.m.s/rad" min="0" start="1.0" description="joint 1 viscous friction, joint side"/>
    <Float64 name="joint1_coulomb" valueReference="16" causality="parameter" variability="fixed" unit="N.m" min="0" start="2.0" description="joint 1 Coulomb friction, joint side (smoothed with tanh)"/>
    <Float64 name="joint2_q_min" valueReference="17" causality="parameter" variability="fixed" unit="rad" displayUnit="deg" start="-2.2689280275926285" description="joint 2 range, lower end"/>
    <Float64 name="joint2_q_max" valueReference="18" causality="parameter" variability="fixed" unit="rad" displayUnit="deg" start="2.2689280275926285" description="joint 2 range, upper end"/>
    <Float64 name="joint2_end_stop_offset" valueReference="19" causality="parameter" variability="fixed" unit="rad" displayUnit="deg" min="0" start="0.008726646259971648" description="joint 2 hard stop this far past the range"/>
    <Float64 name="joint2_rotor_inertia" valueReference="20" causality="parameter" variability="fixed" unit="kg.m2" min="0" start="1.4e-05" description="joint 2 motor rotor inertia, motor side"/>
    <Float64 name="joint2_gear_ratio" valueReference="21" causality="parameter" variability="fixed" unit="1" min="0" start="80.0" description="joint 2 gear ratio (motor turns per joint turn)"/>
    <Float64 name="joint2_torque_max" valueReference="22" causality="parameter" variability="fixed" unit="N.m" min="0" start="30.0" description="joint 2 motor torque limit, joint side"/>
    <Float64 name="joint2_viscous" valueReference="23" causality="parameter" variability="fixed" unit="N.m.s/rad" min="0" start="0.5" description="joint 2 viscous friction, joint side"/>
    <Float64 name="joint2_coulomb" valueReference="24" causality="parameter" variability="fixed" unit="N.m" min="0" start="1.0" description="joint 2 Coulomb friction, joint side (smoothed with tanh)"/>
    <Float64 name="end_stop_stiffness" valueReference="25" causality="parameter" variability="fixed" unit="N.m/rad" min="0" start="20000.0" description="end-stop spring"/>
    <Float64 name="end_stop_damping" valueReference="26" causality="parameter" variability="fixed" unit="N.m.s/rad" min="0" start="200.0" description="end-stop damper (pushes only, never pulls)"/>
    <Float64 name="friction_smoothing_velocity" valueReference="27" causality="parameter" variability="fixed" unit="rad/s" min="0" start="0.01" description="Coulomb friction = coulomb * tanh(qd / this)"/>
    <Float64 name="force_sensor_range" valueReference="28" causality="parameter" variability="fixed" unit="N" min="0" start="200.0" description="force sensor range per axis; readings are clipped to it"/>
    <Float64 name="force_sensor_noise_std" valueReference="29" causality="parameter" variability="fixed" unit="N" min="0" start="0.2" description="force sensor white Gaussian noise, per axis, one sample per doStep"/>
    <Float64 name="force_sensor_bias_x" valueReference="30" causality="parameter" variability="fixed" unit="N" start="0.5" description="force sensor bias, tool-frame x"/>
    <Float64 name="force_sensor_bias_y" valueReference="31" causality="parameter" variability="fixed" unit="N" start="-0.3" description="force sensor bias, tool-frame y"/>
    <Float64 name="hand_stiffness" valueReference="32" causality="parameter" variability="fixed" unit="N/m" min="0" start="1000.0" description="operator's hand spring between anchor and tool point"/>
    <Float64 name="hand_damping" valueReference="33" causality="parameter" variability="fixed" unit="N.s/m" min="0" start="20.0" description="operator's hand damper between anchor and tool point"/>
    <Float64 name="brake_stiffness" valueReference="34" causality="parameter" variability="fixed" unit="N.m/rad" min="0" start="100000.0" description="brake: spring toward the angle where it engaged"/>
    <Float64 name="brake_damping" valueReference="35" causality="parameter" variability="fixed" unit="N.m.s/rad" min="0" start="200.0" description="brake: damper"/>
    <Float64 name="joint1_brake_torque" valueReference="36" causality="parameter" variability="fixed" unit="N.m" min="0" start="100.0" description="joint 1 brake holding torque (spring-damper torque is capped here; beyond it the brake slips)"/>
    <Float64 name="joint2_brake_torque" valueReference="37" causality="parameter" variability="fixed" unit="N.m" min="0" start="50.0" description="joint 2 brake holding torque"/>
    <Float64 name="solver_step" valueReference="38" causality="parameter" variability="fixed" unit="s" min="0" start="0.0001" description="fixed internal RK4 step"/>
    <Float64 name="q1_start" valueReference="39" causality="parameter" variability="fixed" unit="rad" displayUnit="deg" start="0.0" description="joint 1 angle at the start"/>
    <Float64 name="q2_start" valueReference="40" causality="parameter" variability="fixed" unit="rad" displayUnit="deg" start="0.0" description="joint 2 angle at the start"/>
    <Float64 name="torque_1" valueReference="41" causality="input" variability="continuous" unit="N.m" start="0.0" description="joint 1 motor torque command, joint side (saturated at joint1_torque_max)"/>
    <Float64 name="torque_2" valueReference="42" causality="input" variability="continuous" unit="N.m" start="0.0" description="joint 2 motor torque command, joint side (saturated at joint2_torque_max)"/>
    <Float64 name="hand_anchor_x" valueReference="43" causality="input" variability="continuous" unit="m" start="0.6" description="operator's hand anchor at the communication point, base frame x"/>
    <Float64 name="hand_anchor_y" valueReference="44" causality="input" variability="continuous" unit="m" start="0.0" description="operator's hand anchor at the communication point, base frame y"/>
    <Float64 name="hand_velocity_x" valueReference="45" causality="input" variability="continuous" unit="m/s" start="0.0" description="hand anchor velocity, base frame x (the anchor moves with it during the step)"/>
    <Float64 name="hand_velocity_y" valueReference="46" causality="input" variability="continuous" unit="m/s" start="0.0" description="hand anchor velocity, base frame y"/>
    <Float64 name="q1" valueReference="47" causality="output" variability="continuous" unit="rad" displayUnit="deg" description="joint 1 encoder angle (quantised)"/>
    <Float64 name="q2" valueReference="48" causality="output" variability="continuous" unit="rad" displayUnit="deg" description="joint 2 encoder angle (quantised)"/>
    <Float64 name="q1_true" valueReference="49" causality="output" variability="continuous" unit="rad" displayUnit="deg" description="joint 1 angle (truth)"/>
    <Float64 name="q2_true" valueReference="50" causality="output" variability="continuous" unit="rad" displayUnit="deg" description="joint 2 angle (truth)"/>
    <Float64 name="qd1" valueReference="51" causality="output" variability="continuous" unit="rad/s" description="joint 1 velocity (truth)"/>
    <Float64 name="qd2" valueReference="52" causality="output" variability="continuous" unit="rad/s" description="joint 2 velocity (truth)"/>
    <Float64 name="force_sensor_x" valueReference="53" causality="output" variability="continuous" unit="N" description="force sensor, tool frame x (along link 2), with bias and noise"/>
    <Float64 name="force_sensor_y" valueReference="54" causality="output" variability="continuous" unit="N" description="force sensor, tool frame y, with bias and noise"/>
    <Float64 name="ee_x" valueReference="55" causality="output" variability="continuous" unit="m" description="tool point, base frame x (truth)"/>
    <Float64 name="ee_y" valueReference="56" causality="output" variability="continuous" unit="m" description="tool point, base frame y (truth)"/>
    <Float64 name="contact_force_x" valueReference="57" causality="output" variability="continuous" unit="N" description="hand force on the tool point, base frame x (truth)"/>
    <Float64 name="contact_force_y" valueReference="58" causality="output" variability="continuous" unit="N" description="hand force on the tool point, base frame y (truth)"/>
    <Float64 name="torque_applied_1" valueReference="59" causality="output" variability="continuous" unit="N.m" description="joint 1 motor torque after enable and saturation"/>
    <Float64 name="torque_applied_2" valueReference="60" causality="output" variability="continuous" unit="N.m" description="joint 2 motor torque after enable and saturation"/>
    <Boolean name="enable" valueReference="100" causality="input" variability="discrete" start="false" description="motor power: false gives zero motor torque"/>
    <Boolean name="brake" valueReference="101" causality="input" variability="discrete" start="false" description="holding brakes on both joints"/>
    <Boolean name="hand_engaged" valueReference="102" causality="input" variability="discrete" start="false" description="the operator holds the tool (hand spring-damper acts)"/>
    <Boolean name="end_stop_1" valueReference="103" causality="output" variability="discrete" description="joint 1 was past an end stop during the last step"/>
    <Boolean name="end_stop_2" valueReference="104" causality="output" variability="discrete" description="joint 2 was past an end stop during the last step"/>
    <Boolean name="brake_engaged" valueReference="105" causality="output" variability="discrete" description="the brakes act"/>
    <Int32 name="joint1_encoder_counts" valueReference="200" causality="parameter" variability="fixed" min="1" start="10000" description="joint 1 encoder counts per motor revolution (joint quantum 2 pi / (counts * gear ratio))"/>
    <Int32 name="joint2_encoder_counts" valueReference="201" causality="parameter" variability="fixed" min="1" start="10000" description="joint 2 encoder counts per motor revolution"/>
    <UInt64 name="seed" valueReference="300" causality="parameter" variability="fixed" start="0" description="seed of the force-sensor noise generator"/>
    <Int64 name="solver_steps" valueReference="400" causality="local" variability="discrete" initial="calculated" description="internal RK4 steps taken since initialization"/>
  </ModelVariables>
  <ModelStructure>
    <Output valueReference="47"/>
    <Output valueReference="48"/>
    <Output valueReference="49"/>
    <Output valueReference="50"/>
    <Output valueReference="51"/>
    <Output valueReference="52"/>
    <Output valueReference="53"/>
    <Output valueReference="54"/>
    <Output valueReference="55"/>
    <Output valueReference="56"/>
    <Output valueReference="57"/>
    <Output valueReference="58"/>
    <Output valueReference="59"/>
    <Output valueReference="60"/>
    <Output valueReference="103"/>
    <Output valueReference="104"/>
    <Output valueReference="105"/>
    <InitialUnknown valueReference="47"/>
    <InitialUnknown valueReference="48"/>
    <InitialUnknown valueReference="49"/>
    <InitialUnknown valueReference="50"/>
    <InitialUnknown valueReference="51"/>
    <InitialUnknown valueReference="52"/>
    <InitialUnknown valueReference="53"/>
    <InitialUnknown valueReference="54"/>
    <InitialUnknown valueReference="55"/>
    <InitialUnknown valueReference="56"/>
    <InitialUnknown valueReference="57"/>
    <InitialUnknown valueReference="58"/>
    <InitialUnknown valueReference="59"/>
    <InitialUnknown valueReference="60"/>
    <InitialUnknown valueReference="103"/>
    <InitialUnknown valueReference="104"/>
    <InitialUnknown valueReference="105"/>
  </ModelStructure>
</fmiModelDescription>
