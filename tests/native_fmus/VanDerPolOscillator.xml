<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="VanDerPolOscillator" guid="{8d2f6a4c-1e9b-4c57-b3a0-7e5d9f2c6b18}"
    description="Van der Pol oscillator; its states are outputs with initial=exact"
    generationTool="hand-written C (dmservo tests/native_fmus)" variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="VanDerPolOscillator" canHandleVariableCommunicationStepSize="true"
      canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <LogCategories>
    <Category name="logStatusError" description="Errors"/>
    <Category name="logAll" description="Everything"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="20" stepSize="0.1"/>
  <ModelVariables>
    <ScalarVariable name="x0" valueReference="0" causality="output" variability="continuous" initial="exact" description="the first state"><Real start="2"/></ScalarVariable>
    <ScalarVariable name="x1" valueReference="1" causality="output" variability="continuous" initial="exact" description="the second state, the derivative of x0"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="mu" valueReference="2" causality="parameter" variability="fixed" description="damping"><Real start="1"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies=""/>
      <Unknown index="2" dependencies=""/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
