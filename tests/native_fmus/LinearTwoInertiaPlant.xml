<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="LinearTwoInertiaPlant" guid="{5c1e0f43-2a7b-4d0e-9b61-7e3f6a2d1c08}"
    description="Linear two-inertia drive (no backlash, friction or bias), plant interface of dmservo (fmus/INTERFACE.md)"
    generationTool="hand-written C (dmservo tests/native_fmus)" variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="LinearTwoInertiaPlant" canHandleVariableCommunicationStepSize="true"
      canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <UnitDefinitions>
    <Unit name="A"><BaseUnit A="1"/></Unit>
    <Unit name="H"><BaseUnit kg="1" m="2" s="-2" A="-2"/></Unit>
    <Unit name="N.m"><BaseUnit kg="1" m="2" s="-2"/></Unit>
    <Unit name="N.m.s/rad"><BaseUnit kg="1" m="2" s="-1" rad="-1"/></Unit>
    <Unit name="N.m/A"><BaseUnit kg="1" m="2" s="-2" A="-1"/></Unit>
    <Unit name="N.m/rad"><BaseUnit kg="1" m="2" s="-2" rad="-1"/></Unit>
    <Unit name="Ohm"><BaseUnit kg="1" m="2" s="-3" A="-2"/></Unit>
    <Unit name="V"><BaseUnit kg="1" m="2" s="-3" A="-1"/></Unit>
    <Unit name="V.s/rad"><BaseUnit kg="1" m="2" s="-2" A="-1" rad="-1"/></Unit>
    <Unit name="kg.m2"><BaseUnit kg="1" m="2"/></Unit>
    <Unit name="rad"><BaseUnit rad="1"/></Unit>
    <Unit name="rad/s"><BaseUnit rad="1" s="-1"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="Errors"/>
    <Category name="logAll" description="Everything"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.001"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous" description="command to both drives"><Real unit="V" start="0"/></ScalarVariable>
    <ScalarVariable name="T_d" valueReference="1" causality="input" variability="continuous" description="load disturbance torque"><Real unit="N.m" start="0"/></ScalarVariable>
    <ScalarVariable name="theta_m" valueReference="2" causality="output" variability="continuous" initial="exact" description="load angle"><Real unit="rad" start="0"/></ScalarVariable>
    <ScalarVariable name="omega_m" valueReference="3" causality="output" variability="continuous" initial="exact" description="load speed"><Real unit="rad/s" start="0"/></ScalarVariable>
    <ScalarVariable name="theta_1" valueReference="4" causality="output" variability="continuous" initial="exact" description="driving wheel 1 angle"><Real unit="rad" start="0"/></ScalarVariable>
    <ScalarVariable name="theta_2" valueReference="5" causality="output" variability="continuous" initial="exact" description="driving wheel 2 angle"><Real unit="rad" start="0"/></ScalarVariable>
    <ScalarVariable name="omega_1" valueReference="6" causality="output" variability="continuous" initial="exact" description="driving wheel 1 speed"><Real unit="rad/s" start="0"/></ScalarVariable>
    <ScalarVariable name="omega_2" valueReference="7" causality="output" variability="continuous" initial="exact" description="driving wheel 2 speed"><Real unit="rad/s" start="0"/></ScalarVariable>
    <ScalarVariable name="i_1" valueReference="8" causality="output" variability="continuous" initial="exact" description="armature current 1"><Real unit="A" start="0"/></ScalarVariable>
    <ScalarVariable name="i_2" valueReference="9" causality="output" variability="continuous" initial="exact" description="armature current 2"><Real unit="A" start="0"/></ScalarVariable>
    <ScalarVariable name="tau_1" valueReference="10" causality="output" variability="continuous" initial="exact" description="shaft torque 1"><Real unit="N.m" start="0"/></ScalarVariable>
    <ScalarVariable name="tau_2" valueReference="11" causality="output" variability="continuous" initial="exact" description="shaft torque 2"><Real unit="N.m" start="0"/></ScalarVariable>
    <ScalarVariable name="J_d" valueReference="12" causality="parameter" variability="fixed" description="inertia of each driving wheel"><Real unit="kg.m2" start="0.185" min="1e-9"/></ScalarVariable>
    <ScalarVariable name="J_m" valueReference="13" causality="parameter" variability="fixed" description="load inertia"><Real unit="kg.m2" start="0.028" min="1e-9"/></ScalarVariable>
    <ScalarVariable name="b_d" valueReference="14" causality="parameter" variability="fixed" description="viscous friction of each drive"><Real unit="N.m.s/rad" start="1.2" min="0"/></ScalarVariable>
    <ScalarVariable name="b_m" valueReference="15" causality="parameter" variability="fixed" description="viscous friction of the load"><Real unit="N.m.s/rad" start="1.3" min="0"/></ScalarVariable>
    <ScalarVariable name="k" valueReference="16" causality="parameter" variability="fixed" description="shaft stiffness"><Real unit="N.m/rad" start="560" min="1e-9"/></ScalarVariable>
    <ScalarVariable name="c" valueReference="17" causality="parameter" variability="fixed" description="shaft damping"><Real unit="N.m.s/rad" start="0.15" min="0"/></ScalarVariable>
    <ScalarVariable name="R" valueReference="18" causality="parameter" variability="fixed" description="armature resistance"><Real unit="Ohm" start="1" min="1e-9"/></ScalarVariable>
    <ScalarVariable name="L" valueReference="19" causality="parameter" variability="fixed" description="armature inductance"><Real unit="H" start="0.005" min="1e-9"/></ScalarVariable>
    <ScalarVariable name="C_e" valueReference="20" causality="parameter" variability="fixed" description="back-EMF constant"><Real unit="V.s/rad" start="1" min="1e-9"/></ScalarVariable>
    <ScalarVariable name="k_d" valueReference="21" causality="parameter" variability="fixed" description="torque constant"><Real unit="N.m/A" start="1" min="1e-9"/></ScalarVariable>
    <ScalarVariable name="h_max" valueReference="22" causality="parameter" variability="fixed" description="largest RK4 sub-step"><Real unit="s" start="0.0001" min="1e-9"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="3" dependencies=""/>
      <Unknown index="4" dependencies=""/>
      <Unknown index="5" dependencies=""/>
      <Unknown index="6" dependencies=""/>
      <Unknown index="7" dependencies=""/>
      <Unknown index="8" dependencies=""/>
      <Unknown index="9" dependencies=""/>
      <Unknown index="10" dependencies=""/>
      <Unknown index="11" dependencies=""/>
      <Unknown index="12" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
