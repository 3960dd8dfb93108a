<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="Counter" guid="{3f1b7d5e-2c48-4a6f-9e0d-8b1c2a7f4e63}"
    description="Counts the seconds; ends the simulation (fmi2Discard, fmi2Terminated) when the count reaches 10"
    generationTool="hand-written C (dmservo tests/native_fmus)" variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="Counter" canHandleVariableCommunicationStepSize="true"
      canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <LogCategories>
    <Category name="logStatusError" description="Errors"/>
    <Category name="logAll" description="Everything"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.2"/>
  <ModelVariables>
    <ScalarVariable name="counter" valueReference="0" causality="output" variability="discrete" initial="exact" description="counts the seconds"><Integer start="1" max="10"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1"/>
    </Outputs>
  </ModelStructure>
</fmiModelDescription>
