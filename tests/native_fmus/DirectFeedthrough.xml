<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="DirectFeedthrough" guid="{c4e2a9d1-5b7f-4e38-a061-2f9d8c3b7e15}"
    description="Each output is its input at once (direct feedthrough), for every FMI 2.0 type"
    generationTool="hand-written C (dmservo tests/native_fmus)" variableNamingConvention="structured" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="DirectFeedthrough" canHandleVariableCommunicationStepSize="true"
      canNotUseMemoryManagementFunctions="true" canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <TypeDefinitions>
    <SimpleType name="Option">
      <Enumeration>
        <Item name="Option1" value="1" description="the first option"/>
        <Item name="Option2" value="2" description="the second option"/>
      </Enumeration>
    </SimpleType>
  </TypeDefinitions>
  <LogCategories>
    <Category name="logStatusError" description="Errors"/>
    <Category name="logAll" description="Everything"/>
  </LogCategories>
  <DefaultExperiment startTime="0" stopTime="2"/>
  <ModelVariables>
    <ScalarVariable name="real_continuous_in" valueReference="0" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="real_continuous_out" valueReference="1" causality="output" variability="continuous" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="real_discrete_in" valueReference="2" causality="input" variability="discrete"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="real_discrete_out" valueReference="3" causality="output" variability="discrete" initial="calculated"><Real/></ScalarVariable>
    <ScalarVariable name="integer_in" valueReference="4" causality="input" variability="discrete"><Integer start="0"/></ScalarVariable>
    <ScalarVariable name="integer_out" valueReference="5" causality="output" variability="discrete" initial="calculated"><Integer/></ScalarVariable>
    <ScalarVariable name="boolean_in" valueReference="6" causality="input" variability="discrete"><Boolean start="false"/></ScalarVariable>
    <ScalarVariable name="boolean_out" valueReference="7" causality="output" variability="discrete" initial="calculated"><Boolean/></ScalarVariable>
    <ScalarVariable name="string_in" valueReference="8" causality="input" variability="discrete"><String start="Set me!"/></ScalarVariable>
    <ScalarVariable name="string_out" valueReference="9" causality="output" variability="discrete" initial="calculated"><String/></ScalarVariable>
    <ScalarVariable name="enumeration_in" valueReference="10" causality="input" variability="discrete"><Enumeration declaredType="Option" start="1"/></ScalarVariable>
    <ScalarVariable name="enumeration_out" valueReference="11" causality="output" variability="discrete" initial="calculated"><Enumeration declaredType="Option"/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="2" dependencies="1" dependenciesKind="constant"/>
      <Unknown index="4" dependencies="3" dependenciesKind="constant"/>
      <Unknown index="6" dependencies="5" dependenciesKind="constant"/>
      <Unknown index="8" dependencies="7" dependenciesKind="constant"/>
      <Unknown index="10" dependencies="9" dependenciesKind="constant"/>
      <Unknown index="12" dependencies="11" dependenciesKind="constant"/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="2" dependencies="1" dependenciesKind="constant"/>
      <Unknown index="4" dependencies="3" dependenciesKind="constant"/>
      <Unknown index="6" dependencies="5" dependenciesKind="constant"/>
      <Unknown index="8" dependencies="7" dependenciesKind="constant"/>
      <Unknown index="10" dependencies="9" dependenciesKind="constant"/>
      <Unknown index="12" dependencies="11" dependenciesKind="constant"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
