<mujoco model="train-0-0003">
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
    <body name="torso/0" pos="0.0 0.0 0.297487373" quat="1.0 0.0 0.0 0.0">
      <freejoint name="root" />
      <geom name="torso/0" type="sphere" size="0.1" pos="0.0 0.0 0.0" quat="1.0 0.0 0.0 0.0" density="500.0" friction="0.7 0.1 0.1" />
      <body name="limb/0" pos="0.070710678119 0.0 -0.070710678119" quat="1.0 0.0 0.0 0.0">
        <joint name="limbx/0" type="hinge" axis="0.707106781187 0.0 0.707106781187" pos="-0.035355339059 0.0 0.035355339059" damping="1.0" stiffness="1.0" armature="1.0" range="-0.5235987755982988 1.0471975511965976" />
        <joint name="limby/0" type="hinge" axis="0.0 1.0 0.0" pos="-0.035355339059 0.0 0.035355339059" damping="1.0" stiffness="1.0" armature="1.0" range="-1.0471975511965976 1.0471975511965976" />
        <geom name="limb/0" type="capsule" size="0.05 0.125" pos="0.088388347648 0.0 -0.088388347648" quat="0.382683432365 0.0 0.923879532511 0.0" density="500.0" friction="0.7 0.1 0.1" />
        <body name="limb/1" pos="0.070710678118 0.035355339059 -0.106066017178" quat="1.0 0.0 0.0 0.0">
          <joint name="limbx/1" type="hinge" axis="0.5 0.5 -0.707106781187" pos="0.035355339059 -0.035355339059 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-0.7853981633974483 0.7853981633974483" />
          <joint name="limby/1" type="hinge" axis="0.5 0.5 0.707106781187" pos="0.035355339059 -0.035355339059 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 0.7853981633974483" />
          <geom name="limb/1" type="capsule" size="0.05 0.125" pos="-0.088388347648 0.088388347648 0.0" quat="0.707106781187 -0.5 -0.5 0.0" density="500.0" friction="0.7 0.1 0.1" />
          <body name="limb/3" pos="-0.070710678118 0.141421356237 0.0" quat="1.0 0.0 0.0 0.0">
            <joint name="limbx/3" type="hinge" axis="0.5 -0.5 0.707106781187" pos="-0.035355339059 -0.035355339059 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-1.5707963267948966 0.0" />
            <geom name="limb/3" type="capsule" size="0.05 0.125" pos="0.088388347648 0.088388347648 0.0" quat="0.707106781187 -0.5 0.5 0.0" density="500.0" friction="0.7 0.1 0.1" />
          </body>
        </body>
        <body name="limb/2" pos="0.070710678119 -0.035355339059 -0.106066017178" quat="1.0 0.0 0.0 0.0">
          <joint name="limbx/2" type="hinge" axis="0.5 -0.5 -0.707106781187" pos="0.035355339059 0.035355339059 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-0.7853981633974483 0.7853981633974483" />
          <joint name="limby/2" type="hinge" axis="-0.5 0.5 -0.707106781187" pos="0.035355339059 0.035355339059 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 0.7853981633974483" />
          <geom name="limb/2" type="capsule" size="0.05 0.125" pos="-0.088388347648 -0.088388347648 0.0" quat="0.707106781187 0.5 -0.5 0.0" density="500.0" friction="0.7 0.1 0.1" />
          <body name="limb/4" pos="-0.070710678119 -0.141421356237 0.0" quat="1.0 0.0 0.0 0.0">
            <joint name="limbx/4" type="hinge" axis="0.5 0.5 0.707106781187" pos="-0.035355339059 0.035355339059 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-1.5707963267948966 0.0" />
            <geom name="limb/4" type="capsule" size="0.05 0.125" pos="0.088388347648 -0.088388347648 0.0" quat="0.707106781187 0.5 0.5 0.0" density="500.0" friction="0.7 0.1 0.1" />
          </body>
        </body>
      </body>
      <body name="limb/5" pos="0.0 -0.1 0.0" quat="1.0 0.0 0.0 0.0">
        <joint name="limbx/5" type="hinge" axis="1.0 0.0 0.0" pos="0.0 0.05 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 1.0471975511965976" />
        <geom name="limb/5" type="capsule" size="0.05 0.125" pos="0.0 -0.125 0.0" quat="0.707106781187 0.707106781187 0.0 0.0" density="500.0" friction="0.7 0.1 0.1" />
      </body>
      <body name="limb/6" pos="0.0 0.1 0.0" quat="1.0 0.0 0.0 0.0">
        <joint name="limbx/6" type="hinge" axis="1.0 0.0 0.0" pos="0.0 -0.05 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="0.0 1.0471975511965976" />
        <geom name="limb/6" type="capsule" size="0.05 0.125" pos="0.0 0.125 0.0" quat="0.707106781187 -0.707106781187 0.0 0.0" density="500.0" friction="0.7 0.1 0.1" />
      </body>
      <body name="limb/7" pos="-0.1 0.0 0.0" quat="1.0 0.0 0.0 0.0">
        <joint name="limbx/7" type="hinge" axis="0.0 0.0 -1.0" pos="0.05 0.0 0.0" damping="1.0" stiffness="1.0" armature="1.0" range="-1.0471975511965976 1.0471975511965976" />
        <geom name="limb/7" type="capsule" size="0.05 0.125" pos="-0.125 0.0 0.0" quat="0.707106781187 0.0 -0.707106781187 0.0" density="500.0" friction="0.7 0.1 0.1" />
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="limbx/0" joint="limbx/0" gear="250.0" ctrlrange="-1.0 1.0" />
    <motor name="limby/0" joint="limby/0" gear="250.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/1" joint="limbx/1" gear="200.0" ctrlrange="-1.0 1.0" />
    <motor name="limby/1" joint="limby/1" gear="250.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/3" joint="limbx/3" gear="150.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/2" joint="limbx/2" gear="200.0" ctrlrange="-1.0 1.0" />
    <motor name="limby/2" joint="limby/2" gear="250.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/4" joint="limbx/4" gear="150.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/5" joint="limbx/5" gear="150.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/6" joint="limbx/6" gear="150.0" ctrlrange="-1.0 1.0" />
    <motor name="limbx/7" joint="limbx/7" gear="200.0" ctrlrange="-1.0 1.0" />
  </actuator>
  <contact>
    <exclude name="limb/1:limb/2" body1="limb/1" body2="limb/2" />
  </contact>
</mujoco>
