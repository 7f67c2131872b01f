//! `modelDescription.xml` (FMI 2.0, section 2.2): what an FMU says it is,
//! read before any of its code is loaded, so that a wrong FMU is refused by
//! name instead of run.

use std::fmt;

use crate::FmiError;

/// A variable's causality (FMI 2.0, 2.2.7).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    /// Set by the master before initialization.
    Parameter,
    /// Computed from parameters.
    CalculatedParameter,
    /// Set by the master at communication points.
    Input,
    /// Read by the master.
    Output,
    /// Internal (the default).
    Local,
    /// The independent variable (time).
    Independent,
}

impl fmt::Display for Causality {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Causality::Parameter => "parameter",
            Causality::CalculatedParameter => "calculatedParameter",
            Causality::Input => "input",
            Causality::Output => "output",
            Causality::Local => "local",
            Causality::Independent => "independent",
        })
    }
}

/// A variable's type element (FMI 2.0, 2.2.7).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VariableType {
    /// `<Real>`.
    Real,
    /// `<Integer>`.
    Integer,
    /// `<Boolean>`.
    Boolean,
    /// `<String>`.
    String,
    /// `<Enumeration>`.
    Enumeration,
}

impl fmt::Display for VariableType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            VariableType::Real => "Real",
            VariableType::Integer => "Integer",
            VariableType::Boolean => "Boolean",
            VariableType::String => "String",
            VariableType::Enumeration => "Enumeration",
        })
    }
}

/// One `<ScalarVariable>`.
#[derive(Debug, Clone, PartialEq)]
pub struct ScalarVariable {
    /// Its name, unique in the FMU.
    pub name: String,
    /// The handle the C API takes.
    pub value_reference: u32,
    /// How it is exchanged.
    pub causality: Causality,
    /// Its type.
    pub variable_type: VariableType,
    /// The `start` attribute, as written.
    pub start: Option<String>,
    /// The `unit` attribute of a Real, as written.
    pub unit: Option<String>,
}

/// The `<CoSimulation>` element.
#[derive(Debug, Clone, PartialEq)]
pub struct CoSimulation {
    /// The library's base name (`binaries/<platform>/<id>.so`).
    pub model_identifier: String,
    /// Only one instance may live in a process.
    pub can_be_instantiated_only_once_per_process: bool,
    /// The FMU needs an external tool to run (refused: none is here).
    pub needs_execution_tool: bool,
}

/// What an FMU declares.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDescription {
    /// `fmiVersion`.
    pub fmi_version: String,
    /// `modelName`.
    pub model_name: String,
    /// `guid`, handed back to fmi2Instantiate.
    pub guid: String,
    /// The co-simulation interface.
    pub co_simulation: CoSimulation,
    /// `<DefaultExperiment stepSize>`, s.
    pub default_step_s: Option<f64>,
    /// The variables, in file order.
    pub variables: Vec<ScalarVariable>,
}

fn bool_attribute(node: roxmltree::Node, name: &str) -> Result<bool, FmiError> {
    match node.attribute(name) {
        None | Some("false") => Ok(false),
        Some("true") => Ok(true),
        Some(other) => Err(FmiError::ModelDescription(format!(
            "<{}> {name}=\"{other}\" is not a boolean",
            node.tag_name().name()
        ))),
    }
}

impl ModelDescription {
    /// Parses and checks a model description: FMI 2.0, co-simulation,
    /// every variable with a name, a value reference, a known causality and
    /// one type element.
    pub fn parse(xml: &str) -> crate::Result<Self> {
        let doc = roxmltree::Document::parse(xml)
            .map_err(|e| FmiError::ModelDescription(format!("not well-formed XML: {e}")))?;
        let root = doc.root_element();
        if root.tag_name().name() != "fmiModelDescription" {
            return Err(FmiError::ModelDescription(format!(
                "the root element is <{}>, not <fmiModelDescription>",
                root.tag_name().name()
            )));
        }
        let required = |name: &str| {
            root.attribute(name).map(str::to_owned).ok_or_else(|| {
                FmiError::ModelDescription(format!("<fmiModelDescription> has no {name}"))
            })
        };
        let fmi_version = required("fmiVersion")?;
        if fmi_version != "2.0" {
            return Err(FmiError::Version { found: fmi_version });
        }
        let model_name = required("modelName")?;
        let guid = required("guid")?;
        let child = |name: &str| root.children().find(|n| n.has_tag_name(name));
        let Some(cs) = child("CoSimulation") else {
            return Err(FmiError::ModelExchangeOnly { model: model_name });
        };
        let co_simulation = CoSimulation {
            model_identifier: cs
                .attribute("modelIdentifier")
                .ok_or_else(|| {
                    FmiError::ModelDescription("<CoSimulation> has no modelIdentifier".into())
                })?
                .to_owned(),
            can_be_instantiated_only_once_per_process: bool_attribute(
                cs,
                "canBeInstantiatedOnlyOncePerProcess",
            )?,
            needs_execution_tool: bool_attribute(cs, "needsExecutionTool")?,
        };
        let default_step_s = match child("DefaultExperiment").and_then(|n| n.attribute("stepSize"))
        {
            None => None,
            Some(v) => Some(v.trim().parse::<f64>().map_err(|_| {
                FmiError::ModelDescription(format!(
                    "<DefaultExperiment> stepSize=\"{v}\" is not a number"
                ))
            })?),
        };
        let variables = match child("ModelVariables") {
            None => Vec::new(),
            Some(vars) => vars
                .children()
                .filter(|n| n.has_tag_name("ScalarVariable"))
                .map(parse_variable)
                .collect::<crate::Result<_>>()?,
        };
        Ok(ModelDescription {
            fmi_version,
            model_name,
            guid,
            co_simulation,
            default_step_s,
            variables,
        })
    }

    /// The model description inside the FMU file at `path`, read without
    /// unpacking the rest.
    pub fn read_from_fmu(path: &std::path::Path) -> crate::Result<Self> {
        use std::io::Read;
        let not_an_fmu = |reason: String| crate::package::not_an_fmu(path, reason);
        let mut archive = crate::package::open_archive(path)?;
        let mut xml = String::new();
        archive
            .by_name("modelDescription.xml")
            .map_err(|_| not_an_fmu("it has no modelDescription.xml".into()))?
            .read_to_string(&mut xml)
            .map_err(|e| not_an_fmu(format!("modelDescription.xml: {e}")))?;
        Self::parse(&xml)
    }

    /// The variable called `name`.
    pub fn variable(&self, name: &str) -> Option<&ScalarVariable> {
        self.variables.iter().find(|v| v.name == name)
    }

    /// The Real variable `name` with causality `expected`, or an error that
    /// names the variable, its `role` and what is wrong.
    pub fn real(
        &self,
        name: &str,
        role: &str,
        expected: Causality,
    ) -> crate::Result<&ScalarVariable> {
        let v = self
            .variable(name)
            .ok_or_else(|| FmiError::MissingVariable {
                name: name.to_owned(),
                role: role.to_owned(),
            })?;
        if v.causality != expected {
            return Err(FmiError::Causality {
                name: name.to_owned(),
                role: role.to_owned(),
                found: v.causality,
                expected: match expected {
                    Causality::Input => "input",
                    Causality::Output => "output",
                    Causality::Parameter => "parameter",
                    _ => "another causality",
                },
            });
        }
        if v.variable_type != VariableType::Real {
            return Err(FmiError::Type {
                name: name.to_owned(),
                role: role.to_owned(),
                found: v.variable_type,
                expected: "Real",
            });
        }
        Ok(v)
    }
}

fn parse_variable(node: roxmltree::Node) -> crate::Result<ScalarVariable> {
    let name = node
        .attribute("name")
        .ok_or_else(|| FmiError::ModelDescription("a <ScalarVariable> has no name".into()))?
        .to_owned();
    let bad = |what: String| FmiError::ModelDescription(format!("variable \"{name}\": {what}"));
    let value_reference = node
        .attribute("valueReference")
        .ok_or_else(|| bad("no valueReference".into()))?
        .trim()
        .parse::<u32>()
        .map_err(|_| bad("valueReference is not an unsigned integer".into()))?;
    let causality = match node.attribute("causality").unwrap_or("local") {
        "parameter" => Causality::Parameter,
        "calculatedParameter" => Causality::CalculatedParameter,
        "input" => Causality::Input,
        "output" => Causality::Output,
        "local" => Causality::Local,
        "independent" => Causality::Independent,
        other => return Err(bad(format!("unknown causality \"{other}\""))),
    };
    let Some(type_node) = node.children().find(|n| n.is_element()) else {
        return Err(bad("no type element (<Real>, <Integer>, ...)".into()));
    };
    let variable_type = match type_node.tag_name().name() {
        "Real" => VariableType::Real,
        "Integer" => VariableType::Integer,
        "Boolean" => VariableType::Boolean,
        "String" => VariableType::String,
        "Enumeration" => VariableType::Enumeration,
        other => return Err(bad(format!("unknown type element <{other}>"))),
    };
    Ok(ScalarVariable {
        value_reference,
        causality,
        variable_type,
        start: type_node.attribute("start").map(str::to_owned),
        unit: type_node.attribute("unit").map(str::to_owned),
        name,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="twist" guid="{1}">
  <CoSimulation modelIdentifier="twist" canBeInstantiatedOnlyOncePerProcess="true"/>
  <DefaultExperiment stepSize="0.001"/>
  <ModelVariables>
    <ScalarVariable name="u" valueReference="0" causality="input" variability="continuous"><Real start="0"/></ScalarVariable>
    <ScalarVariable name="phi" valueReference="1" causality="output"><Real unit="rad"/></ScalarVariable>
    <ScalarVariable name="n" valueReference="2" causality="parameter" variability="fixed"><Integer start="3"/></ScalarVariable>
  </ModelVariables>
</fmiModelDescription>"#;

    #[test]
    fn a_co_simulation_description_is_read() {
        let md = ModelDescription::parse(GOOD).unwrap();
        assert_eq!(md.co_simulation.model_identifier, "twist");
        assert!(md.co_simulation.can_be_instantiated_only_once_per_process);
        assert_eq!(md.default_step_s, Some(0.001));
        assert_eq!(md.variables.len(), 3);
        let phi = md
            .real("phi", "the twist angle", Causality::Output)
            .unwrap();
        assert_eq!(phi.value_reference, 1);
        assert_eq!(phi.unit.as_deref(), Some("rad"));
    }

    #[test]
    fn a_wrong_description_is_refused_by_name() {
        let err = |xml: &str| ModelDescription::parse(xml).unwrap_err().to_string();
        let e = err(&GOOD.replace("fmiVersion=\"2.0\"", "fmiVersion=\"3.0\""));
        assert!(e.contains("fmiVersion is \"3.0\""), "{e}");
        let e = err(&GOOD.replace(
            "<CoSimulation modelIdentifier=\"twist\" canBeInstantiatedOnlyOncePerProcess=\"true\"/>",
            "<ModelExchange modelIdentifier=\"twist\"/>",
        ));
        assert!(e.contains("model exchange only"), "{e}");
        let e = err(&GOOD.replace("valueReference=\"1\"", ""));
        assert!(e.contains("variable \"phi\": no valueReference"), "{e}");
        let e = err("<fmiModelDescription fmiVersion=\"2.0\"");
        assert!(e.contains("not well-formed"), "{e}");

        let md = ModelDescription::parse(GOOD).unwrap();
        let e = md
            .real("psi", "the twist angle", Causality::Output)
            .unwrap_err()
            .to_string();
        assert_eq!(e, "the FMU has no variable \"psi\" (the twist angle)");
        let e = md
            .real("u", "the twist angle", Causality::Output)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "variable \"u\" (the twist angle) has causality input, needs output"
        );
        let e = md
            .real("n", "a parameter", Causality::Parameter)
            .unwrap_err()
            .to_string();
        assert_eq!(
            e,
            "variable \"n\" (a parameter) is of type Integer, needs Real"
        );
    }
}
