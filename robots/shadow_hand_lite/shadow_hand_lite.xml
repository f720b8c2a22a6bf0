<!--
  Shadow Dexterous Hand Lite (right hand), authored for apricot.
  16 joints, 13 position actuators, fixed wrist, primitive collision geoms only.
  Mounted palm-down with the fingers pointing down; the object is added by
  apricot.scene (one convex mesh per superquadric shape).
  Every number's source and every simplification: README.md beside this file.
-->
<mujoco model="shadow_hand_lite">
  <compiler angle="radian" autolimits="true"/>

  <option timestep="0.008333333333333333" integrator="implicitfast" cone="elliptic" impratio="3"
          solver="Newton" iterations="6" ls_iterations="8"/>

  <default>
    <default class="lite">
      <joint axis="1 0 0" armature="0.001" damping="0.1"/>
      <!-- hand geoms: contype 2 / conaffinity 1 never collide with each other, only with the
           object (contype 1 / conaffinity 2); fingertips add bit 4 so tip-tip pairs collide -->
      <geom contype="2" conaffinity="1" condim="3" rgba="0.16 0.16 0.16 1" friction="1 0.005 0.0001"/>
      <position kp="10" forcerange="-2 2"/>
      <site group="4" size="0.003" rgba="1 0.3 0.3 1"/>
      <default class="tip">
        <geom contype="6" conaffinity="5" rgba="0.25 0.25 0.25 1"/>
      </default>
      <default class="knuckle">
        <joint axis="0 -1 0" range="-0.349066 0.349066"/>
        <position kp="5" ctrlrange="-0.349066 0.349066"/>
      </default>
      <default class="proximal">
        <joint range="-0.261799 1.5708"/>
        <position ctrlrange="-0.261799 1.5708"/>
      </default>
      <default class="middle_distal">
        <joint range="0 1.5708"/>
        <position kp="5" ctrlrange="0 3.14159"/>
      </default>
      <default class="thbase">
        <joint axis="0 0 -1" range="-1.0472 1.0472"/>
        <position kp="10" ctrlrange="-1.0472 1.0472" forcerange="-5 5"/>
      </default>
      <default class="thproximal">
        <joint range="0 1.22173"/>
        <position kp="10" ctrlrange="0 1.22173" forcerange="-3 3"/>
      </default>
      <default class="thmiddle">
        <joint axis="0 -1 0" range="-0.698132 0.698132"/>
        <position kp="5" ctrlrange="-0.698132 0.698132" forcerange="-2 2"/>
      </default>
      <default class="thdistal">
        <joint range="-0.261799 1.5708"/>
        <position kp="5" ctrlrange="-0.261799 1.5708" forcerange="-1 1"/>
      </default>
    </default>
  </default>

  <worldbody>
    <light pos="0 0 0.6" dir="0 0 -1" directional="true"/>
    <!-- palm frame: fingers along +z, palmar side -y. quat maps palm x->world y,
         palm y->world z (palm faces down), palm z->world x. -->
    <body name="palm" childclass="lite" pos="-0.095 0 0.08" quat="0.5 0.5 0.5 0.5">
      <inertial mass="0.3" pos="0 0 0.035" diaginertia="0.0005287 0.0003581 0.000191"/>
      <geom name="palm" type="box" size="0.038 0.011 0.048" pos="0.004 0 0.047"/>
      <body name="ffknuckle" pos="0.033 0 0.095">
        <inertial mass="0.008" pos="0 0 0" diaginertia="3.2e-07 2.6e-07 2.6e-07"/>
        <joint name="FFJ4" class="knuckle"/>
        <body name="ffproximal">
          <inertial mass="0.03" pos="0 0 0.0225" diaginertia="1e-05 9.8e-06 1.8e-06"/>
          <joint name="FFJ3" class="proximal"/>
          <geom name="ffproximal" type="capsule" size="0.009" fromto="0 0 0.005 0 0 0.045"/>
          <body name="ffmiddle" pos="0 0 0.045">
            <inertial mass="0.017" pos="0 0 0.0125" diaginertia="2.7e-06 2.6e-06 8.7e-07"/>
            <joint name="FFJ2" class="middle_distal"/>
            <geom name="ffmiddle" type="capsule" size="0.009" fromto="0 0 0 0 0 0.025"/>
            <body name="ffdistal" pos="0 0 0.025">
              <inertial mass="0.013" pos="0 0 0.0130769" diaginertia="1.28092e-06 1.12092e-06 5.3e-07"/>
              <joint name="FFJ1" class="middle_distal"/>
              <geom name="ffdistal" class="tip" type="capsule" size="0.008" fromto="0 0 0 0 0 0.018"/>
              <site name="fftip" pos="0 0 0.018"/>
            </body>
          </body>
        </body>
      </body>
      <body name="mfknuckle" pos="0.011 0 0.099">
        <inertial mass="0.008" pos="0 0 0" diaginertia="3.2e-07 2.6e-07 2.6e-07"/>
        <joint name="MFJ4" class="knuckle"/>
        <body name="mfproximal">
          <inertial mass="0.03" pos="0 0 0.0225" diaginertia="1e-05 9.8e-06 1.8e-06"/>
          <joint name="MFJ3" class="proximal"/>
          <geom name="mfproximal" type="capsule" size="0.009" fromto="0 0 0.005 0 0 0.045"/>
          <body name="mfmiddle" pos="0 0 0.045">
            <inertial mass="0.017" pos="0 0 0.0125" diaginertia="2.7e-06 2.6e-06 8.7e-07"/>
            <joint name="MFJ2" class="middle_distal"/>
            <geom name="mfmiddle" type="capsule" size="0.009" fromto="0 0 0 0 0 0.025"/>
            <body name="mfdistal" pos="0 0 0.025">
              <inertial mass="0.013" pos="0 0 0.0130769" diaginertia="1.28092e-06 1.12092e-06 5.3e-07"/>
              <joint name="MFJ1" class="middle_distal"/>
              <geom name="mfdistal" class="tip" type="capsule" size="0.008" fromto="0 0 0 0 0 0.018"/>
              <site name="mftip" pos="0 0 0.018"/>
            </body>
          </body>
        </body>
      </body>
      <body name="rfknuckle" pos="-0.011 0 0.095">
        <inertial mass="0.008" pos="0 0 0" diaginertia="3.2e-07 2.6e-07 2.6e-07"/>
        <joint name="RFJ4" class="knuckle" axis="0 1 0"/>
        <body name="rfproximal">
          <inertial mass="0.03" pos="0 0 0.0225" diaginertia="1e-05 9.8e-06 1.8e-06"/>
          <joint name="RFJ3" class="proximal"/>
          <geom name="rfproximal" type="capsule" size="0.009" fromto="0 0 0.005 0 0 0.045"/>
          <body name="rfmiddle" pos="0 0 0.045">
            <inertial mass="0.017" pos="0 0 0.0125" diaginertia="2.7e-06 2.6e-06 8.7e-07"/>
            <joint name="RFJ2" class="middle_distal"/>
            <geom name="rfmiddle" type="capsule" size="0.009" fromto="0 0 0 0 0 0.025"/>
            <body name="rfdistal" pos="0 0 0.025">
              <inertial mass="0.013" pos="0 0 0.0130769" diaginertia="1.28092e-06 1.12092e-06 5.3e-07"/>
              <joint name="RFJ1" class="middle_distal"/>
              <geom name="rfdistal" class="tip" type="capsule" size="0.008" fromto="0 0 0 0 0 0.018"/>
              <site name="rftip" pos="0 0 0.018"/>
            </body>
          </body>
        </body>
      </body>
      <body name="thbase" pos="0.034 -0.00858 0.029" quat="0.92388 0 0.382683 0">
        <inertial mass="0.01" pos="0 0 0" diaginertia="1.6e-07 1.6e-07 1.6e-07"/>
        <joint name="THJ5" class="thbase"/>
        <body name="thproximal">
          <inertial mass="0.04" pos="0 0 0.019" diaginertia="1.36e-05 1.36e-05 3.13e-06"/>
          <joint name="THJ4" class="thproximal"/>
          <geom name="thproximal" type="capsule" size="0.0105" fromto="0 0 0.011 0 0 0.029"/>
          <!-- THJ3 is fixed on the Lite: the hub is welded at its zero angle -->
          <body name="thmiddle" pos="0 0 0.038">
            <inertial mass="0.025" pos="0 0 0.016" diaginertia="6.1e-06 6.1e-06 1.5e-06"/>
            <joint name="THJ2" class="thmiddle"/>
            <geom name="thmiddle" type="capsule" size="0.0095" fromto="0 0 0.002 0 0 0.03"/>
            <body name="thdistal" pos="0 0 0.032" quat="0.707107 0 0 -0.707107">
              <inertial mass="0.017" pos="0 0 0.0145588" diaginertia="2.37794e-06 2.27794e-06 1e-06"/>
              <joint name="THJ1" class="thdistal"/>
              <geom name="thdistal" class="tip" type="capsule" size="0.009" fromto="0 0 0 0 0 0.02"/>
              <site name="thtip" pos="0 0 0.02"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <fixed name="FFJ0"><joint joint="FFJ2" coef="1"/><joint joint="FFJ1" coef="1"/></fixed>
    <fixed name="MFJ0"><joint joint="MFJ2" coef="1"/><joint joint="MFJ1" coef="1"/></fixed>
    <fixed name="RFJ0"><joint joint="RFJ2" coef="1"/><joint joint="RFJ1" coef="1"/></fixed>
    <!-- passive coupling springs: J2 - J1 -> 0, standing in for the Lite's coupling spring so
         the J1/J2 split of a J0 command is defined (without it the split is a free null space) -->
    <fixed name="FFJ21" stiffness="1" damping="0.02"><joint joint="FFJ2" coef="1"/><joint joint="FFJ1" coef="-1"/></fixed>
    <fixed name="MFJ21" stiffness="1" damping="0.02"><joint joint="MFJ2" coef="1"/><joint joint="MFJ1" coef="-1"/></fixed>
    <fixed name="RFJ21" stiffness="1" damping="0.02"><joint joint="RFJ2" coef="1"/><joint joint="RFJ1" coef="-1"/></fixed>
  </tendon>

  <actuator>
    <position name="A_FFJ4" joint="FFJ4" class="knuckle"/>
    <position name="A_FFJ3" joint="FFJ3" class="proximal"/>
    <position name="A_FFJ0" tendon="FFJ0" class="middle_distal"/>
    <position name="A_MFJ4" joint="MFJ4" class="knuckle"/>
    <position name="A_MFJ3" joint="MFJ3" class="proximal"/>
    <position name="A_MFJ0" tendon="MFJ0" class="middle_distal"/>
    <position name="A_RFJ4" joint="RFJ4" class="knuckle"/>
    <position name="A_RFJ3" joint="RFJ3" class="proximal"/>
    <position name="A_RFJ0" tendon="RFJ0" class="middle_distal"/>
    <position name="A_THJ5" joint="THJ5" class="thbase"/>
    <position name="A_THJ4" joint="THJ4" class="thproximal"/>
    <position name="A_THJ2" joint="THJ2" class="thmiddle"/>
    <position name="A_THJ1" joint="THJ1" class="thdistal"/>
  </actuator>
</mujoco>
