<?xml version="1.0" encoding="UTF-8"?>

<scenario:scenario xmlns:scenario="urn:roborescue:map:scenario">
  <scenario:refuge scenario:location="203" scenario:bedCapacity="7" />
  <scenario:fire scenario:location="201" />
  <scenario:hydrant scenario:location="304" />
  <scenario:civilian scenario:location="201" />
  <scenario:civilian scenario:location="201" />
  <scenario:civilian scenario:location="202" />
  <scenario:civilian scenario:location="303" />
  <scenario:firebrigade scenario:location="301" />
  <scenario:firebrigade scenario:location="303" />
  <scenario:policeforce scenario:location="302" />
  <scenario:ambulanceteam scenario:location="304" />
</scenario:scenario>
