<?xml version="1.0" encoding="UTF-8"?>

<rcr:map xmlns:rcr="urn:roborescue:map:gml" xmlns:gml="http://www.opengis.net/gml" xmlns:xlink="http://www.w3.org/1999/xlink">
  <rcr:nodelist>
    <gml:Node gml:id="0">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1002.2500,2004.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="1">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1020.2500,2004.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="2">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1020.2500,2012.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="3">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1010.2500,2012.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="4">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1010.2500,2020.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="5">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1002.2500,2020.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="6">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1005.2500,2026.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="7">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1025.2500,2026.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="8">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1015.2507,2040.7509</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="9">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1035.2500,2005.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="10">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1055.2500,2005.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="11">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1055.2500,2020.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="12">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1050.2500,2020.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="13">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1040.2500,2020.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="14">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1035.2500,2020.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="15">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1046.2500,2030.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="16">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1058.2500,2030.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="17">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1062.2500,2044.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="18">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1046.2500,2044.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="19">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1000.2500,2020.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="20">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1030.2500,2020.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="21">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1030.2500,2026.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="22">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1000.2500,2026.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="23">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1060.2500,2020.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="24">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1060.2500,2026.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="25">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1046.2500,2026.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="26">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1040.2500,2026.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="27">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1046.2500,2060.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="28">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1040.2500,2060.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="29">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1075.2500,2015.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
    <gml:Node gml:id="30">
      <gml:pointProperty>
        <gml:Point>
          <gml:coordinates>1075.2500,2031.7500</gml:coordinates>
        </gml:Point>
      </gml:pointProperty>
    </gml:Node>
  </rcr:nodelist>
  <rcr:edgelist>
    <gml:Edge gml:id="100">
      <gml:directedNode orientation="-" xlink:href="#0"/>
      <gml:directedNode orientation="+" xlink:href="#1"/>
    </gml:Edge>
    <gml:Edge gml:id="101">
      <gml:directedNode orientation="-" xlink:href="#1"/>
      <gml:directedNode orientation="+" xlink:href="#2"/>
    </gml:Edge>
    <gml:Edge gml:id="102">
      <gml:directedNode orientation="-" xlink:href="#2"/>
      <gml:directedNode orientation="+" xlink:href="#3"/>
    </gml:Edge>
    <gml:Edge gml:id="103">
      <gml:directedNode orientation="-" xlink:href="#3"/>
      <gml:directedNode orientation="+" xlink:href="#4"/>
    </gml:Edge>
    <gml:Edge gml:id="104">
      <gml:directedNode orientation="-" xlink:href="#4"/>
      <gml:directedNode orientation="+" xlink:href="#5"/>
    </gml:Edge>
    <gml:Edge gml:id="105">
      <gml:directedNode orientation="-" xlink:href="#5"/>
      <gml:directedNode orientation="+" xlink:href="#0"/>
    </gml:Edge>
    <gml:Edge gml:id="106">
      <gml:directedNode orientation="-" xlink:href="#6"/>
      <gml:directedNode orientation="+" xlink:href="#7"/>
    </gml:Edge>
    <gml:Edge gml:id="107">
      <gml:directedNode orientation="-" xlink:href="#7"/>
      <gml:directedNode orientation="+" xlink:href="#8"/>
    </gml:Edge>
    <gml:Edge gml:id="108">
      <gml:directedNode orientation="-" xlink:href="#8"/>
      <gml:directedNode orientation="+" xlink:href="#6"/>
    </gml:Edge>
    <gml:Edge gml:id="109">
      <gml:directedNode orientation="-" xlink:href="#9"/>
      <gml:directedNode orientation="+" xlink:href="#10"/>
    </gml:Edge>
    <gml:Edge gml:id="110">
      <gml:directedNode orientation="-" xlink:href="#10"/>
      <gml:directedNode orientation="+" xlink:href="#11"/>
    </gml:Edge>
    <gml:Edge gml:id="111">
      <gml:directedNode orientation="-" xlink:href="#11"/>
      <gml:directedNode orientation="+" xlink:href="#12"/>
    </gml:Edge>
    <gml:Edge gml:id="112">
      <gml:directedNode orientation="-" xlink:href="#12"/>
      <gml:directedNode orientation="+" xlink:href="#13"/>
    </gml:Edge>
    <gml:Edge gml:id="113">
      <gml:directedNode orientation="-" xlink:href="#13"/>
      <gml:directedNode orientation="+" xlink:href="#14"/>
    </gml:Edge>
    <gml:Edge gml:id="114">
      <gml:directedNode orientation="-" xlink:href="#14"/>
      <gml:directedNode orientation="+" xlink:href="#9"/>
    </gml:Edge>
    <gml:Edge gml:id="115">
      <gml:directedNode orientation="-" xlink:href="#15"/>
      <gml:directedNode orientation="+" xlink:href="#16"/>
    </gml:Edge>
    <gml:Edge gml:id="116">
      <gml:directedNode orientation="-" xlink:href="#16"/>
      <gml:directedNode orientation="+" xlink:href="#17"/>
    </gml:Edge>
    <gml:Edge gml:id="117">
      <gml:directedNode orientation="-" xlink:href="#17"/>
      <gml:directedNode orientation="+" xlink:href="#18"/>
    </gml:Edge>
    <gml:Edge gml:id="118">
      <gml:directedNode orientation="-" xlink:href="#18"/>
      <gml:directedNode orientation="+" xlink:href="#15"/>
    </gml:Edge>
    <gml:Edge gml:id="119">
      <gml:directedNode orientation="-" xlink:href="#19"/>
      <gml:directedNode orientation="+" xlink:href="#5"/>
    </gml:Edge>
    <gml:Edge gml:id="120">
      <gml:directedNode orientation="-" xlink:href="#4"/>
      <gml:directedNode orientation="+" xlink:href="#20"/>
    </gml:Edge>
    <gml:Edge gml:id="121">
      <gml:directedNode orientation="-" xlink:href="#20"/>
      <gml:directedNode orientation="+" xlink:href="#21"/>
    </gml:Edge>
    <gml:Edge gml:id="122">
      <gml:directedNode orientation="-" xlink:href="#21"/>
      <gml:directedNode orientation="+" xlink:href="#7"/>
    </gml:Edge>
    <gml:Edge gml:id="123">
      <gml:directedNode orientation="-" xlink:href="#6"/>
      <gml:directedNode orientation="+" xlink:href="#22"/>
    </gml:Edge>
    <gml:Edge gml:id="124">
      <gml:directedNode orientation="-" xlink:href="#22"/>
      <gml:directedNode orientation="+" xlink:href="#19"/>
    </gml:Edge>
    <gml:Edge gml:id="125">
      <gml:directedNode orientation="-" xlink:href="#20"/>
      <gml:directedNode orientation="+" xlink:href="#13"/>
    </gml:Edge>
    <gml:Edge gml:id="126">
      <gml:directedNode orientation="-" xlink:href="#12"/>
      <gml:directedNode orientation="+" xlink:href="#23"/>
    </gml:Edge>
    <gml:Edge gml:id="127">
      <gml:directedNode orientation="-" xlink:href="#23"/>
      <gml:directedNode orientation="+" xlink:href="#24"/>
    </gml:Edge>
    <gml:Edge gml:id="128">
      <gml:directedNode orientation="-" xlink:href="#24"/>
      <gml:directedNode orientation="+" xlink:href="#25"/>
    </gml:Edge>
    <gml:Edge gml:id="129">
      <gml:directedNode orientation="-" xlink:href="#25"/>
      <gml:directedNode orientation="+" xlink:href="#26"/>
    </gml:Edge>
    <gml:Edge gml:id="130">
      <gml:directedNode orientation="-" xlink:href="#26"/>
      <gml:directedNode orientation="+" xlink:href="#21"/>
    </gml:Edge>
    <gml:Edge gml:id="131">
      <gml:directedNode orientation="-" xlink:href="#25"/>
      <gml:directedNode orientation="+" xlink:href="#15"/>
    </gml:Edge>
    <gml:Edge gml:id="132">
      <gml:directedNode orientation="-" xlink:href="#18"/>
      <gml:directedNode orientation="+" xlink:href="#27"/>
    </gml:Edge>
    <gml:Edge gml:id="133">
      <gml:directedNode orientation="-" xlink:href="#27"/>
      <gml:directedNode orientation="+" xlink:href="#28"/>
    </gml:Edge>
    <gml:Edge gml:id="134">
      <gml:directedNode orientation="-" xlink:href="#28"/>
      <gml:directedNode orientation="+" xlink:href="#26"/>
    </gml:Edge>
    <gml:Edge gml:id="135">
      <gml:directedNode orientation="-" xlink:href="#23"/>
      <gml:directedNode orientation="+" xlink:href="#29"/>
    </gml:Edge>
    <gml:Edge gml:id="136">
      <gml:directedNode orientation="-" xlink:href="#29"/>
      <gml:directedNode orientation="+" xlink:href="#30"/>
    </gml:Edge>
    <gml:Edge gml:id="137">
      <gml:directedNode orientation="-" xlink:href="#30"/>
      <gml:directedNode orientation="+" xlink:href="#24"/>
    </gml:Edge>
  </rcr:edgelist>
  <rcr:buildinglist>
    <rcr:building gml:id="201">
      <gml:Face rcr:floors="2" rcr:buildingcode="0" rcr:importance="1">
        <gml:directedEdge orientation="+" xlink:href="#100"/>
        <gml:directedEdge orientation="+" xlink:href="#101"/>
        <gml:directedEdge orientation="+" xlink:href="#102"/>
        <gml:directedEdge orientation="+" xlink:href="#103"/>
        <gml:directedEdge orientation="+" xlink:href="#104" rcr:neighbour="301"/>
        <gml:directedEdge orientation="+" xlink:href="#105"/>
      </gml:Face>
    </rcr:building>
    <rcr:building gml:id="202">
      <gml:Face rcr:floors="1" rcr:buildingcode="1" rcr:importance="1">
        <gml:directedEdge orientation="+" xlink:href="#106" rcr:neighbour="301"/>
        <gml:directedEdge orientation="+" xlink:href="#107"/>
        <gml:directedEdge orientation="+" xlink:href="#108"/>
      </gml:Face>
    </rcr:building>
    <rcr:building gml:id="203">
      <gml:Face rcr:floors="3" rcr:buildingcode="2" rcr:importance="1">
        <gml:directedEdge orientation="+" xlink:href="#109"/>
        <gml:directedEdge orientation="+" xlink:href="#110"/>
        <gml:directedEdge orientation="+" xlink:href="#111"/>
        <gml:directedEdge orientation="+" xlink:href="#112" rcr:neighbour="302"/>
        <gml:directedEdge orientation="+" xlink:href="#113"/>
        <gml:directedEdge orientation="+" xlink:href="#114"/>
      </gml:Face>
    </rcr:building>
    <rcr:building gml:id="204">
      <gml:Face rcr:floors="1" rcr:buildingcode="0" rcr:importance="3">
        <gml:directedEdge orientation="+" xlink:href="#115"/>
        <gml:directedEdge orientation="+" xlink:href="#116"/>
        <gml:directedEdge orientation="+" xlink:href="#117"/>
        <gml:directedEdge orientation="+" xlink:href="#118" rcr:neighbour="303"/>
      </gml:Face>
    </rcr:building>
  </rcr:buildinglist>
  <rcr:roadlist>
    <rcr:road gml:id="301">
      <gml:Face>
        <gml:directedEdge orientation="+" xlink:href="#119"/>
        <gml:directedEdge orientation="-" xlink:href="#104" rcr:neighbour="201"/>
        <gml:directedEdge orientation="+" xlink:href="#120"/>
        <gml:directedEdge orientation="+" xlink:href="#121" rcr:neighbour="302"/>
        <gml:directedEdge orientation="+" xlink:href="#122"/>
        <gml:directedEdge orientation="-" xlink:href="#106" rcr:neighbour="202"/>
        <gml:directedEdge orientation="+" xlink:href="#123"/>
        <gml:directedEdge orientation="+" xlink:href="#124"/>
      </gml:Face>
    </rcr:road>
    <rcr:road gml:id="302">
      <gml:Face>
        <gml:directedEdge orientation="+" xlink:href="#125"/>
        <gml:directedEdge orientation="-" xlink:href="#112" rcr:neighbour="203"/>
        <gml:directedEdge orientation="+" xlink:href="#126"/>
        <gml:directedEdge orientation="+" xlink:href="#127" rcr:neighbour="304"/>
        <gml:directedEdge orientation="+" xlink:href="#128"/>
        <gml:directedEdge orientation="+" xlink:href="#129" rcr:neighbour="303"/>
        <gml:directedEdge orientation="+" xlink:href="#130"/>
        <gml:directedEdge orientation="-" xlink:href="#121" rcr:neighbour="301"/>
      </gml:Face>
    </rcr:road>
    <rcr:road gml:id="303">
      <gml:Face>
        <gml:directedEdge orientation="-" xlink:href="#129" rcr:neighbour="302"/>
        <gml:directedEdge orientation="+" xlink:href="#131"/>
        <gml:directedEdge orientation="-" xlink:href="#118" rcr:neighbour="204"/>
        <gml:directedEdge orientation="+" xlink:href="#132"/>
        <gml:directedEdge orientation="+" xlink:href="#133"/>
        <gml:directedEdge orientation="+" xlink:href="#134"/>
      </gml:Face>
    </rcr:road>
    <rcr:road gml:id="304">
      <gml:Face>
        <gml:directedEdge orientation="+" xlink:href="#135"/>
        <gml:directedEdge orientation="+" xlink:href="#136"/>
        <gml:directedEdge orientation="+" xlink:href="#137"/>
        <gml:directedEdge orientation="-" xlink:href="#127" rcr:neighbour="302"/>
      </gml:Face>
    </rcr:road>
  </rcr:roadlist>
</rcr:map>
