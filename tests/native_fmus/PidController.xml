<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="PidController" guid="{9a4d7c21-6e0b-4f83-a5d2-1b8c3e7f0a64}"
    description="Sampled PID controller with anti-windup, controller interface of dmservo (fmus/INTERFACE.md)"
    generationTool="hand-written C (dmservo tests/native_fmus)" variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="PidController" canHandleVariableCommunicationStepSize="true"
      canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <UnitDefinitions>
    <Unit name="V"><BaseUnit kg="1" m="2" s="-3" A="-1"/></Unit>
    <Unit name="V/rad"><BaseUnit kg="1" m="2" s="-3" A="-1" rad="-1"/></Unit>
    <Unit name="V.s/rad"><BaseUnit kg="1" m="2" s="-2" A="-1" rad="-1"/></Unit>
    <Unit name="V/(rad.s)"><BaseUnit kg="1" m="2" s="-4" A="-1" rad="-1"/></Unit>
    <Unit name="rad"><BaseUnit rad="1"/></Unit>
    <Unit name="s"><BaseUnit s="1"/></Unit>
  </UnitDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="Errors"/>
    <Category name="logAll" description="Everything"/>
  </LogCategories>
  <ModelVariables>
    <ScalarVariable name="theta_ref" valueReference="0" causality="input" variability="continuous" description="reference angle, read at sample instants"><Real unit="rad" start="0"/></ScalarVariable>
    <ScalarVariable name="theta_m" valueReference="1" causality="input" variability="continuous" description="measured load angle, read at sample instants"><Real unit="rad" start="0"/></ScalarVariable>
    <ScalarVariable name="u" valueReference="2" causality="output" variability="discrete" initial="exact" description="command u(k), held over [t_k, t_k + Ts)"><Real unit="V" start="0"/></ScalarVariable>
    <ScalarVariable name="e" valueReference="3" causality="output" variability="discrete" initial="exact" description="tracking error theta_m(k) - theta_ref(k)"><Real unit="rad" start="0"/></ScalarVariable>
    <ScalarVariable name="Ts" valueReference="4" causality="parameter" variability="fixed" description="sample period"><Real unit="s" start="0.01" min="1e-9"/></ScalarVariable>
    <ScalarVariable name="k_p" valueReference="5" causality="parameter" variability="tunable" description="proportional gain"><Real unit="V/rad" start="300" min="0"/></ScalarVariable>
    <ScalarVariable name="k_i" valueReference="6" causality="parameter" variability="tunable" description="integral gain"><Real unit="V/(rad.s)" start="1500" min="0"/></ScalarVariable>
    <ScalarVariable name="k_d" valueReference="7" causality="parameter" variability="tunable" description="derivative gain"><Real unit="V.s/rad" start="12" min="0"/></ScalarVariable>
    <ScalarVariable name="u_max" valueReference="8" causality="parameter" variability="tunable" description="command limit"><Real unit="V" start="50" min="1e-9"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="3" dependencies=""/>
      <Unknown index="4" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
