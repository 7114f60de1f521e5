"""Fire-ART class -> IFC entity, predefined type and element type, per schema (DESIGN §3.8)."""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class IfcMapping:
    occurrence: str               # IFC4/IFC4X3 occurrence class
    type_class: str               # element type class
    predefined: str               # PredefinedType of the occurrence/type
    user_type: str | None = None  # ObjectType/ElementType when predefined is USERDEFINED
    body: str = "box"             # "box" or "cylinder"
    size_m: tuple = (0.3, 0.3, 0.1)   # box (w, h, d) or cylinder (radius, height)
    ifc2x3_occurrence: str = "IfcBuildingElementProxy"
    common_pset: str | None = None


MAPPING = {
    "fire_extinguisher": IfcMapping("IfcFireSuppressionTerminal", "IfcFireSuppressionTerminalType", "USERDEFINED",
                                    "FIREEXTINGUISHER", "cylinder", (0.08, 0.6), "IfcFlowTerminal",
                                    "Pset_FireSuppressionTerminalTypeCommon"),
    "fire_blanket": IfcMapping("IfcFireSuppressionTerminal", "IfcFireSuppressionTerminalType", "USERDEFINED",
                               "FIREBLANKET", "box", (0.28, 0.32, 0.07), "IfcFlowTerminal",
                               "Pset_FireSuppressionTerminalTypeCommon"),
    "fire_hose_reel": IfcMapping("IfcFireSuppressionTerminal", "IfcFireSuppressionTerminalType", "HOSEREEL", None,
                                 "box", (0.6, 0.6, 0.22), "IfcFlowTerminal", "Pset_FireSuppressionTerminalTypeCommon"),
    "sprinkler": IfcMapping("IfcFireSuppressionTerminal", "IfcFireSuppressionTerminalType", "SPRINKLER", None,
                            "cylinder", (0.035, 0.07), "IfcFlowTerminal", "Pset_FireSuppressionTerminalTypeCommon"),
    "smoke_detector": IfcMapping("IfcSensor", "IfcSensorType", "SMOKESENSOR", None, "cylinder", (0.06, 0.045),
                                 "IfcDistributionControlElement", "Pset_SensorTypeCommon"),
    "fire_call_point": IfcMapping("IfcAlarm", "IfcAlarmType", "BREAKGLASSBUTTON", None, "box", (0.09, 0.09, 0.05),
                                  "IfcDistributionControlElement", "Pset_AlarmTypeCommon"),
    "fire_alarm": IfcMapping("IfcAlarm", "IfcAlarmType", "BELL", None, "cylinder", (0.08, 0.07),
                             "IfcDistributionControlElement", "Pset_AlarmTypeCommon"),
    "emergency_light": IfcMapping("IfcLightFixture", "IfcLightFixtureType", "SECURITYLIGHTING", None, "box",
                                  (0.35, 0.12, 0.06), "IfcFlowTerminal", "Pset_LightFixtureTypeCommon"),
    "fire_exit_sign": IfcMapping("IfcSign", "IfcSignType", "PICTORAL", None, "box", (0.4, 0.18, 0.02),
                                 "IfcBuildingElementProxy"),
    "fire_door_sign": IfcMapping("IfcSign", "IfcSignType", "PICTORAL", None, "box", (0.3, 0.1, 0.005),
                                 "IfcBuildingElementProxy"),
    "fire_equipment_sign": IfcMapping("IfcSign", "IfcSignType", "PICTORAL", None, "box", (0.2, 0.2, 0.005),
                                      "IfcBuildingElementProxy"),
    "piping_system": IfcMapping("IfcPipeSegment", "IfcPipeSegmentType", "RIGIDSEGMENT", None, "cylinder",
                                (0.05, 1.0), "IfcFlowSegment", "Pset_PipeSegmentTypeCommon"),
    "emergency_door_release": IfcMapping("IfcSwitchingDevice", "IfcSwitchingDeviceType", "TOGGLESWITCH", None,
                                         "box", (0.09, 0.09, 0.05), "IfcFlowController",
                                         "Pset_SwitchingDeviceTypeCommon"),
    "firefighting_lift_switch": IfcMapping("IfcSwitchingDevice", "IfcSwitchingDeviceType", "TOGGLESWITCH", None,
                                           "box", (0.12, 0.14, 0.03), "IfcFlowController",
                                           "Pset_SwitchingDeviceTypeCommon"),
    "hidden_fire_equipment": IfcMapping("IfcBuildingElementProxy", "IfcBuildingElementProxyType", "USERDEFINED",
                                        "HIDDENFIREEQUIPMENT", "box", (0.65, 0.8, 0.03), "IfcBuildingElementProxy"),
}

def half_size_m(cls: str) -> float:
    """Half the largest dimension of the class's typical body (a cylinder: its radius or half height)."""
    m = MAPPING[cls]
    if m.body == "cylinder":
        return max(m.size_m[0], m.size_m[1] / 2)
    return max(m.size_m) / 2


TOGGLE_SWITCH_TYPE = {"emergency_door_release": "BREAKGLASS", "firefighting_lift_switch": "KEYOPERATED"}
IFC2X3_TYPE = {  # IFC2X3 has no IfcSign/IfcAlarm... occurrences: a generic occurrence with a typed type
    "IfcFireSuppressionTerminalType": "IfcFireSuppressionTerminalType", "IfcSensorType": "IfcSensorType",
    "IfcAlarmType": "IfcAlarmType", "IfcLightFixtureType": "IfcLightFixtureType",
    "IfcPipeSegmentType": "IfcPipeSegmentType", "IfcSwitchingDeviceType": "IfcSwitchingDeviceType",
}


def resolve(cls: str, schema: str) -> tuple[str, str | None, str | None, str | None]:
    """(occurrence class, type class, predefined type, user-defined type name) for a schema."""
    m = MAPPING[cls]
    if schema.startswith("IFC2X3"):
        type_class = IFC2X3_TYPE.get(m.type_class)
        if type_class is None:
            return "IfcBuildingElementProxy", None, None, cls.upper().replace("_", "")
        predefined = m.predefined
        user = m.user_type
        if type_class == "IfcLightFixtureType":
            predefined, user = "USERDEFINED", "SECURITYLIGHTING"
        if type_class == "IfcSwitchingDeviceType":
            predefined, user = "USERDEFINED", "BreakGlass" if cls == "emergency_door_release" else "KeyOperated"
        if type_class == "IfcAlarmType" and predefined == "BREAKGLASSBUTTON":
            predefined = "BREAKGLASSBUTTON"
        return m.ifc2x3_occurrence, type_class, predefined, user
    if m.occurrence == "IfcSign" and not schema.startswith("IFC4X3"):
        return "IfcBuildingElementProxy", "IfcBuildingElementProxyType", "USERDEFINED", cls.upper().replace("_", "")
    return m.occurrence, m.type_class, m.predefined, m.user_type
