<?xml version="1.0"?>
<!--
  mavland_f450: the F450 that ships in the jsbsim wheel, plus rotor drag.

  Every component file (metrics, mass, gear, propulsion, effectors, flight control, sensors,
  aero) is the wheel's own F450 file: sitl/jsbsim_fdm.py links them next to this file at run
  time. What this wrapper adds:
  - version="2.0", the format JSBSim 1.2/1.3 reads (the wheel's F450.xml says 3.0 and JSBSim
    warns that results are unpredictable);
  - skids, not wheels: the wheel's Gear.xml has three BOGEY (wheel) contacts with 2 % rolling
    friction, so a landed F450 rolled like a cart in the wind (45 cm in 3 s of 1 m/s gusty wind
    before its auto-disarm); here the same three points, friction and springs as STRUCTURE
    contacts (static 0.8 / dynamic 0.5 friction in every direction: landing-gear skids on the ground);
  - two forces along the body x and y axes (the rotor plane) whose magnitudes mavland sets each
    controller period to model rotor (induced) drag, -k * body-frame airspeed. The F450 aero
    model alone has a 0.016 m^2 reference area and no rotor drag, so wind would barely move it.
-->
<fdm_config name="mavland_f450" version="2.0" release="BETA">
    <fileheader>
        <author>mavland</author>
        <description>F450 quadrotor (jsbsim wheel) with rotor drag for wind response</description>
    </fileheader>
    <metrics file="Metrics.xml"/>
    <mass_balance file="Mass.xml"/>
    <ground_reactions>
        <contact name="Front_Center" type="STRUCTURE">
            <location unit="M"><x>-0.1016</x><y>0.0</y><z>-0.1524</z></location>
            <static_friction>0.8</static_friction>
            <dynamic_friction>0.5</dynamic_friction>
            <spring_coeff unit="N/M">3000</spring_coeff>
            <damping_coeff unit="N/M/SEC">100</damping_coeff>
        </contact>
        <contact name="Aft_Left" type="STRUCTURE">
            <location unit="M"><x>0.1016</x><y>-0.1016</y><z>-0.1524</z></location>
            <static_friction>0.8</static_friction>
            <dynamic_friction>0.5</dynamic_friction>
            <spring_coeff unit="N/M">3000</spring_coeff>
            <damping_coeff unit="N/M/SEC">100</damping_coeff>
        </contact>
        <contact name="Aft_Right" type="STRUCTURE">
            <location unit="M"><x>0.1016</x><y>0.1016</y><z>-0.1524</z></location>
            <static_friction>0.8</static_friction>
            <dynamic_friction>0.5</dynamic_friction>
            <spring_coeff unit="N/M">3000</spring_coeff>
            <damping_coeff unit="N/M/SEC">100</damping_coeff>
        </contact>
    </ground_reactions>
    <external_reactions>
        <force name="rotor_drag_x" frame="BODY" unit="LBS">
            <location unit="M"><x>0</x><y>0</y><z>0</z></location>
            <direction><x>1</x><y>0</y><z>0</z></direction>
        </force>
        <force name="rotor_drag_y" frame="BODY" unit="LBS">
            <location unit="M"><x>0</x><y>0</y><z>0</z></location>
            <direction><x>0</x><y>1</y><z>0</z></direction>
        </force>
    </external_reactions>
    <propulsion file="Propulsion.xml"/>
    <system file="Effectors.xml"/>
    <flight_control file="FlightControl.xml"/>
    <system file="SensorImu.xml"/>
    <system file="SensorBaro.xml"/>
    <system file="SensorGps.xml"/>
    <aerodynamics file="Aero.xml"/>
</fdm_config>
