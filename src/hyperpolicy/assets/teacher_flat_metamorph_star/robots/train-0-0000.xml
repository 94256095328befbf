<mujoco model="train-0-0000">
  <compiler angle="radian" inertiafromgeom="auto" />
  <option timestep="0.005">
    <flag filterparent="disable" />
  </option>
  <default>
    <joint damping="1" stiffness="1" armature="1" limited="true" solimplimit="0 0.99 0.01" />
    <geom condim="3" friction="0.7 0.1 0.1" material="self" />
    <motor ctrlrange="-1 1" ctrllimited="true" />
  </default>
  <asset>
    <material name="self" rgba=".7 .5 .3 1" />
  </asset>
  <worldbody>
    <body name="torso/0" pos="0.0 0.0 0.5" quat="1.0 0.0 0.0 0.0">
      <freejoint name="root" />
      <geom name="torso/0" type="sphere" size="0.1" pos="0.0 0.0 0.0" quat="1.0 0.0 0.0 0.0" density="700.0" friction="0.7 0.1 0.1" />
      <body name="limb/0" pos="0.0 0.0 -0.1" quat="1.0 0.0 0.0 0.0">
        <joint name="limbx/0" type="hinge" axis="1.0 0.0 0.0" pos="0.0 0.0 0.05" damping="1.0" stiffness="1.0" armature="1.0" range="-0.7853981633974483 0.0" />
        <geom name="limb/0" type="capsule" size="0.05 0.175" pos="0.0 0.0 -0.175" quat="0.0 1.0 0.0 0.0" density="700.0" friction="0.7 0.1 0.1" />
        <body name="limb/1" pos="0.0 0.05 -0.2" quat="1.0 0.0 0.0 0.0">
          <joint name="limbx/1" type="hinge" axis="1.0 0.0 0.0" pos="0.0 -0.05 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-0.7853981633974483 0.0" />
          <joint name="limby/1" type="hinge" axis="0.0 0.0 1.0" pos="0.0 -0.05 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-1.5707963267948966 0.0" />
          <geom name="limb/1" type="capsule" size="0.05 0.225" pos="0.0 0.225 0.0" quat="0.707106781187 -0.707106781187 0.0 0.0" density="700.0" friction="0.7 0.1 0.1" />
        </body>
        <body name="limb/2" pos="0.0 -0.05 -0.2" quat="1.0 0.0 0.0 0.0">
          <joint name="limbx/2" type="hinge" axis="1.0 0.0 0.0" pos="0.0 0.05 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-0.7853981633974483 0.0" />
          <joint name="limby/2" type="hinge" axis="0.0 0.0 -1.0" pos="0.0 0.05 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-1.5707963267948966 0.0" />
          <geom name="limb/2" type="capsule" size="0.05 0.225" pos="0.0 -0.225 0.0" quat="0.707106781187 0.707106781187 0.0 0.0" density="700.0" friction="0.7 0.1 0.1" />
        </body>
        <body name="limb/3" pos="-0.05 0.0 -0.35" quat="1.0 0.0 0.0 0.0">
          <joint name="limbx/3" type="hinge" axis="0.0 0.0 -1.0" pos="0.05 0.0 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-0.7853981633974483 0.0" />
          <geom name="limb/3" type="capsule" size="0.05 0.175" pos="-0.175 0.0 0.0" quat="0.707106781187 0.0 -0.707106781187 0.0" density="700.0" friction="0.7 0.1 0.1" />
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="limbx/0" joint="limbx/0" gear="150.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/1" joint="limbx/1" gear="300.0" ctrlrange="-1.0 1.0" />
    <motor name="limby/1" joint="limby/1" gear="200.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/2" joint="limbx/2" gear="300.0" ctrlrange="-1.0 1.0" />
    <motor name="limby/2" joint="limby/2" gear="200.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/3" joint="limbx/3" gear="300.0" ctrlrange="-1.0 1.0" />
  </actuator>
  <contact>
    <exclude name="limb/1:limb/2" body1="limb/1" body2="limb/2" />
  </contact>
</mujoco>
