<?xml version="1.0"?>
<!--
  Holybro X500-class quadrotor for the uavsar PX4 SITL harness (see docs/vehicle.md).

  JSBSim has no multirotor model: the four rotor thrusts and the rotor reaction torque are
  external reactions whose magnitudes the harness (harness/vehicle.py) sets every step from a
  first-order motor model computed in Python. JSBSim integrates the rigid body, gravity, the
  Earth model, the atmosphere and wind, body drag and the ground contacts.

  Frames: locations are in JSBSim's structural frame (x aft, y right, z up) with the CG at the
  structural origin; directions of the external reactions are in the BODY frame (x forward,
  y right, z down, PX4's FRD).

  The numbers in <mass_balance> and the <property value=...> entries are the defaults of
  harness.vehicle.VehicleParams; Vehicle rewrites them from its VehicleParams when it loads the
  model (tests/test_vehicle.py checks that this file and VehicleParams() agree).

  Rotor numbering is PX4's Quadrotor X (CA_ROTORn, HIL_ACTUATOR_CONTROLS controls[n-1]):
    rotor1 front-right CCW, rotor2 rear-left CCW, rotor3 front-left CW, rotor4 rear-right CW.
-->
<fdm_config name="x500" version="2.0" release="BETA">
  <fileheader>
    <author>uavsar harness</author>
    <description>Holybro X500-class quadrotor, about 2 kg with sensors, 0.25 m arms, 10 in props</description>
  </fileheader>

  <metrics>
    <wingarea unit="M2"> 0.05 </wingarea>
    <wingspan unit="M"> 0.5 </wingspan>
    <chord unit="M"> 0.1 </chord>
    <location name="AERORP" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
    <location name="EYEPOINT" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
    <location name="VRP" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
  </metrics>

  <mass_balance>
    <ixx unit="KG*M2"> 0.0217 </ixx>
    <iyy unit="KG*M2"> 0.0217 </iyy>
    <izz unit="KG*M2"> 0.04 </izz>
    <ixy unit="KG*M2"> 0.0 </ixy>
    <ixz unit="KG*M2"> 0.0 </ixz>
    <iyz unit="KG*M2"> 0.0 </iyz>
    <emptywt unit="KG"> 2.0 </emptywt>
    <location name="CG" unit="M"> <x> 0.0 </x> <y> 0.0 </y> <z> 0.0 </z> </location>
  </mass_balance>

  <!-- Four landing-gear feet, 0.12 m below the CG. STRUCTURE contacts: friction in every
       direction (no wheels), stiff and close to critically damped so the vehicle settles. -->
  <ground_reactions>
    <contact type="STRUCTURE" name="foot_front_right">
      <location unit="M"> <x> -0.10 </x> <y> 0.12 </y> <z> -0.12 </z> </location>
      <static_friction> 0.9 </static_friction>
      <dynamic_friction> 0.7 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot_rear_left">
      <location unit="M"> <x> 0.10 </x> <y> -0.12 </y> <z> -0.12 </z> </location>
      <static_friction> 0.9 </static_friction>
      <dynamic_friction> 0.7 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot_front_left">
      <location unit="M"> <x> -0.10 </x> <y> -0.12 </y> <z> -0.12 </z> </location>
      <static_friction> 0.9 </static_friction>
      <dynamic_friction> 0.7 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
    </contact>
    <contact type="STRUCTURE" name="foot_rear_right">
      <location unit="M"> <x> 0.10 </x> <y> 0.12 </y> <z> -0.12 </z> </location>
      <static_friction> 0.9 </static_friction>
      <dynamic_friction> 0.7 </dynamic_friction>
      <spring_coeff unit="N/M"> 2000 </spring_coeff>
      <damping_coeff unit="N/M/SEC"> 60 </damping_coeff>
    </contact>
  </ground_reactions>

  <propulsion/>

  <!-- Rotor thrust (lbs, set by the harness) along body -z at each rotor hub, and the summed
       rotor reaction torque (lbs*ft) about body +z. -->
  <external_reactions>
    <force name="rotor1" frame="BODY">
      <location unit="M"> <x> -0.1768 </x> <y> 0.1768 </y> <z> 0.04 </z> </location>
      <direction> <x> 0.0 </x> <y> 0.0 </y> <z> -1.0 </z> </direction>
    </force>
    <force name="rotor2" frame="BODY">
      <location unit="M"> <x> 0.1768 </x> <y> -0.1768 </y> <z> 0.04 </z> </location>
      <direction> <x> 0.0 </x> <y> 0.0 </y> <z> -1.0 </z> </direction>
    </force>
    <force name="rotor3" frame="BODY">
      <location unit="M"> <x> -0.1768 </x> <y> -0.1768 </y> <z> 0.04 </z> </location>
      <direction> <x> 0.0 </x> <y> 0.0 </y> <z> -1.0 </z> </direction>
    </force>
    <force name="rotor4" frame="BODY">
      <location unit="M"> <x> 0.1768 </x> <y> 0.1768 </y> <z> 0.04 </z> </location>
      <direction> <x> 0.0 </x> <y> 0.0 </y> <z> -1.0 </z> </direction>
    </force>
    <moment name="rotor_yaw" frame="BODY">
      <direction> <x> 0.0 </x> <y> 0.0 </y> <z> 1.0 </z> </direction>
    </moment>
  </external_reactions>

  <!-- Body drag, isotropic and quadratic in the air-relative velocity (body axes):
         F_B = -1/2 rho CdA |v_air| v_air_B,
       and linear rate damping M_B = -c omega_B (rotor flapping and air), both with
       coefficients the harness may overwrite. -->
  <aerodynamics>
    <property value="0.430556"> aero/x500/cda-ft2 </property>          <!-- 0.04 m^2 -->
    <property value="0.003688"> aero/x500/rate-damping-lbsft_s </property> <!-- 0.005 N m s/rad -->
    <axis name="X">
      <function name="aero/x500/drag-x-lbs">
        <product>
          <value> -0.5 </value>
          <property> atmosphere/rho-slugs_ft3 </property>
          <property> aero/x500/cda-ft2 </property>
          <property> velocities/vt-fps </property>
          <property> velocities/u-aero-fps </property>
        </product>
      </function>
    </axis>
    <axis name="Y">
      <function name="aero/x500/drag-y-lbs">
        <product>
          <value> -0.5 </value>
          <property> atmosphere/rho-slugs_ft3 </property>
          <property> aero/x500/cda-ft2 </property>
          <property> velocities/vt-fps </property>
          <property> velocities/v-aero-fps </property>
        </product>
      </function>
    </axis>
    <axis name="Z">
      <function name="aero/x500/drag-z-lbs">
        <product>
          <value> -0.5 </value>
          <property> atmosphere/rho-slugs_ft3 </property>
          <property> aero/x500/cda-ft2 </property>
          <property> velocities/vt-fps </property>
          <property> velocities/w-aero-fps </property>
        </product>
      </function>
    </axis>
    <axis name="ROLL">
      <function name="aero/x500/damping-roll-lbsft">
        <product>
          <value> -1.0 </value>
          <property> aero/x500/rate-damping-lbsft_s </property>
          <property> velocities/p-rad_sec </property>
        </product>
      </function>
    </axis>
    <axis name="PITCH">
      <function name="aero/x500/damping-pitch-lbsft">
        <product>
          <value> -1.0 </value>
          <property> aero/x500/rate-damping-lbsft_s </property>
          <property> velocities/q-rad_sec </property>
        </product>
      </function>
    </axis>
    <axis name="YAW">
      <function name="aero/x500/damping-yaw-lbsft">
        <product>
          <value> -1.0 </value>
          <property> aero/x500/rate-damping-lbsft_s </property>
          <property> velocities/r-rad_sec </property>
        </product>
      </function>
    </axis>
  </aerodynamics>
</fdm_config>
